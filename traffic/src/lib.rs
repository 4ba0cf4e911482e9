//! Traffic-flow measurements of a driver population (`docs/TRAFFIC.md`): what traffic engineers judge a
//! car-following model by, for the learned policy and for IDM on the same lanes.
//!
//! - **String stability** ([`platoon`]): a platoon's head drives a speed disturbance; each follower's
//!   speed deviation against its predecessor's.
//! - **The fundamental diagram** ([`diagram`]): flow and mean speed on rings from free flow to jam; the
//!   capacity and critical density.
//! - **The ring-road experiment** ([`wave`]): Sugiyama et al.'s 22 vehicles on 230 m: whether a wave
//!   forms, how large, how fast it travels.
//! - **Human-likeness** ([`human`]): time-headway, acceleration and jerk distributions on the training road.
//!
//! Every measurement takes any [`genepi_actor::Driver`] (the policy with its envelope, IDM, or another)
//! and a [`Population`] of motivations, and is deterministic from its seed. The lanes are
//! [`genepi_sim::Lane`]s: the training road's drivers, kinematics and observation, without entries and exits.
//!
//! # Layout
//! - [`drive`]: one batched decision per step on a lane.
//! - [`population`]: [`Population`] (mixed, or every driver one δ).
//! - [`platoon`], [`diagram`], [`wave`], [`human`]: the four measurements, each with its config.
//! - [`theory`]: IDM's equilibrium and capacity, and the linear string-stability criterion of any model.
//! - [`stats`]: quantiles, shares, norms, histograms.
//! - [`report`]: [`TrafficPlan`] (every measurement's config) and [`measure`], one driver's [`TrafficReport`].
//! - [`files`]: the CSV files of a run, and another model's read back for comparison.
//! - [`lanes`]: one ring or platoon driven by several drivers on one seed, every vehicle recorded.
//! - [`error`]: the [`Error`] of every measurement.

pub mod diagram;
pub mod drive;
pub mod error;
pub mod files;
pub mod human;
pub mod lanes;
pub mod platoon;
pub mod population;
pub mod report;
pub mod stats;
pub mod theory;
pub mod wave;

pub use diagram::{Diagram, DiagramConfig, DiagramPoint, fundamental_diagram};
pub use error::{Error, Result};
pub use human::{HumanConfig, HumanReport, distributions};
pub use lanes::{LaneExperiment, LaneReading, LaneRun};
pub use platoon::{StringCell, StringConfig, measure_platoon, string_stability};
pub use population::Population;
pub use report::{TrafficPlan, TrafficReport, measure, measure_all};
pub use wave::{WaveConfig, WaveReport, ring_wave, ring_wave_with};

#[cfg(test)]
mod tests;
