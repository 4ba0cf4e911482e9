//! The policy: the D2RL actor and distributional critic of D4PG (`D4PG.md`), the categorical support,
//! policy sets (`shared` or `individual`), and weights as versioned safetensors.
//!
//! # Layout
//! - [`config`]: the shapes and the support, [`NetworkConfig`].
//! - [`ops`]: fused categorical expectation and cross-entropy, with backward passes.
//! - [`params`]: named candle `Var`s, seeded initialisation, safetensors.
//! - [`network`]: the networks, [`ActorNet`], [`CriticNet`] and [`Support`].
//! - [`set`]: [`Policy`] (a learner's online networks), [`PolicySet`] (the actors that drive agents),
//!   [`Sharing`].

pub mod config;
pub mod error;
pub mod network;
pub mod ops;
pub mod params;
pub mod set;

pub use config::NetworkConfig;
pub use error::{Error, Result};
pub use network::{ActorNet, CriticNet, DenseNet, Linear, Support};
pub use params::Params;
pub use set::{Policy, PolicySet, Sharing, TrainingInfo, policy_seed};
