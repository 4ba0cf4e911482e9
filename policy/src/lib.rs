//! The policy: the D2RL actor and distributional critic of D4PG (docs/ALGORITHM.md), the categorical support,
//! policy sets (`shared` or `individual`), and weights as versioned safetensors.
//!
//! # Layout
//! - [`build`]: the genepi version and git commit of this build, as files record them.
//! - [`config`]: the shapes and the support, [`NetworkConfig`].
//! - [`ops`]: fused categorical expectation and cross-entropy, with backward passes.
//! - [`params`]: named candle `Var`s, seeded initialisation, safetensors.
//! - [`network`]: the networks, [`ActorNet`], [`CriticNet`] and [`Support`].
//! - [`monotone`]: the monotone actor's weight signs.
//! - [`onnx`]: the actor as an ONNX model.
//! - [`set`]: [`Policy`] (a learner's online networks), [`PolicySet`] (the actors that drive agents).
//! - [`sharing`]: [`Sharing`], which policy drives which agent.
//! - [`service`]: the `Policy` gRPC service (accelerations for any client) next to the inference it
//!   serves, so that `genepi serve` of a saved file needs no learner.

pub mod build;
pub mod config;
pub mod error;
pub mod monotone;
pub mod network;
pub mod onnx;
pub mod ops;
pub mod params;
pub mod service;
pub mod set;
pub mod sharing;

pub use config::NetworkConfig;
pub use error::{Error, Result};
pub use network::{ActorNet, CriticNet, DenseNet, Linear, Support};
pub use params::Params;
pub use set::{Policy, PolicySet, TrainingInfo};
pub use sharing::{Sharing, policy_seed};
