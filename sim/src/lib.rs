//! The road: single-lane segments full of intrinsically motivated drivers (`docs/ROAD.md`).
//!
//! Pure, synchronous and deterministic from a seed: no async, no tensors. A [`Segment`] steps all its
//! vehicles at once from a slice of actions and reports one [`Outcome`] per agent slot; it allocates
//! nothing per step once built. [`observe`] is the one function that turns a physical
//! [`DriverState`] into the 11-float observation of a [`Layout`], for the simulator and the policy service
//! alike.
//!
//! # Layout
//! - [`config`]: typed configs with the defaults of docs/ROAD.md, and `validate()`; the lanes' configs.
//! - [`dist`]: distributions as data (fixed, uniform, normal, per-agent).
//! - [`events`]: the training events' configs: scripted vehicles (hard braking, stopped, slow,
//!   stop-and-go) and dense entries.
//! - [`script`]: scripted vehicles at run time: the episode's draw, speed plans, tracking.
//! - [`observation`]: driver state, evaluated risk, reward, the observation layouts and function, the
//!   control zones.
//! - [`safety`]: the safety envelope (the ballistic safe acceleration behind a leader that may brake).
//! - [`segment`]: the segment: entry queue, kinematics, collisions, exits, episode ends.
//! - [`metrics`]: per-agent and per-segment episode metrics.
//! - [`idm`]: the Intelligent Driver Model reference driver.
//! - [`limits`]: the bounds of a driver state given from outside (one check for every door) and of
//!   each observation feature.
//! - [`lane`]: a ring and a platoon for traffic-flow measurements (no entries, exits or episodes).
//! - [`scenario`]: the shipped scenarios.

pub mod config;
pub mod dist;
pub mod error;
pub mod events;
pub mod idm;
pub mod lane;
pub mod limits;
pub mod metrics;
pub mod observation;
pub mod safety;
pub mod scenario;
pub mod script;
pub mod segment;

pub use config::{
    Disturbance, EpisodeConfig, MotivationConfig, ObservationConfig, PlatoonConfig, RewardConfig, RingConfig,
    RoadConfig, SegmentConfig, TrafficConfig,
};
pub use dist::Dist;
pub use error::{Error, Result};
pub use events::EventsConfig;
pub use idm::Idm;
pub use lane::{Lane, LaneVehicle};
pub use limits::{FieldError, observation_bounds};
pub use metrics::{AgentMetrics, EpisodeMetrics, SegmentMetrics};
pub use observation::{
    DriverState, FEATURE_SPEED_FLOOR, Features, LEADERS, Layout, Leader, OBS_DIM, OBSERVATION_LAYOUT, Observation,
    Risk, ZONES, ZoneGeometry, observe, reward, risk, zone_speeds,
};
pub use safety::{Envelope, SafetyConfig};
pub use scenario::Scenario;
pub use script::ScriptKind;
pub use segment::{End, Outcome, Segment, StepInfo, VehicleView};

#[cfg(test)]
mod tests;
