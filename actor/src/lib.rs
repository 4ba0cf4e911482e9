//! The acting side: road segments driven by a local copy of the policy set.
//!
//! An [`Actor`] batches every vehicle of every segment it runs into one forward pass per decision,
//! adds Gaussian exploration noise, and turns each agent's decisions into N-step transitions. The
//! [`Evaluator`] runs noise-free rounds on fixed seeds and decides convergence and discrimination
//! (`ROAD.md`); it writes nothing to replay.
//!
//! # Layout
//! - [`actor`]: [`Actor`] and [`ActorConfig`].
//! - [`nstep`]: the N-step writer.
//! - [`evaluator`]: [`Evaluator`], [`EvalConfig`], [`rollout`].
//! - [`layout`]: how agents spread over segments.
//! - [`role`]: actor and evaluator processes over gRPC (parameter subscription, inserts, reports).
//! - [`wire`]: conversions to the wire.

pub mod actor;
pub mod error;
pub mod evaluator;
pub mod layout;
pub mod nstep;
pub mod role;
pub mod wire;

pub use actor::{Actor, ActorConfig};
pub use error::{Error, Result};
pub use evaluator::{Discrimination, EvalConfig, Evaluator, RoundResult, rollout};
pub use nstep::{Decision, NStepWriter};
