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
//! - [`driver`]: who drives an evaluation ([`Driver`]: the policy, IDM, or any other).
//! - [`drive_test`]: the driving test (state probes and closed-loop cases) behind qualification.
//! - [`layout`]: how agents spread over segments.
//! - [`role`]: actor and evaluator processes over gRPC (parameter subscription, inserts, reports).
//! - [`wire`]: conversions to the wire.

pub mod actor;
pub mod drive_test;
pub mod driver;
pub mod error;
pub mod evaluator;
pub mod layout;
pub mod nstep;
pub mod outbox;
pub mod role;
pub mod wire;

pub use actor::{Actor, ActorConfig};
pub use drive_test::{DriveTestConfig, DriveTestReport, drive_test};
pub use driver::{Driver, IdmDriver, PolicyDriver};
pub use error::{Error, Result};
pub use evaluator::{Discrimination, EvalConfig, Evaluator, RoundResult, rollout};
pub use nstep::{Decision, NStepWriter};
