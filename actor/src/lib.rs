//! The acting side: road segments driven by a local copy of the policy set.
//!
//! An [`Actor`] batches every vehicle of every segment it runs into one forward pass per decision,
//! adds Gaussian exploration noise, and turns each agent's decisions into N-step transitions. The
//! [`Evaluator`] runs noise-free rounds on fixed seeds and decides convergence and discrimination
//! (`docs/ROAD.md`); it writes nothing to replay.
//!
//! # Layout
//! - [`actor`]: [`Actor`] and [`ActorConfig`].
//! - [`decision`]: [`DecisionBatch`], one batched decision over several segments (gather, act,
//!   scatter), for the actor, the evaluator and `genepi eval`; [`rollout`], noise-free episodes with a
//!   [`Driver`] (evaluation rounds, the driving test).
//! - [`nstep`]: the N-step writer.
//! - [`evaluator`]: [`Evaluator`], [`EvalConfig`], and "ordered as δ" ([`sort_by_delta`],
//!   [`evaluator::ordered_as`]).
//! - [`driver`]: who drives an evaluation ([`Driver`]: the policy, IDM, or any other).
//! - [`drive_test`]: the driving test (state probes and closed-loop cases) behind qualification.
//! - [`layout`]: how agents spread over segments, and the segments of a run ([`layout::build_segments`]).
//! - Processes over gRPC, one job a module:
//!   - [`role`]: the actor process ([`role::run_actor`]: config, counters, the acting loop, shutdown);
//!     it re-exports the evaluator's and the parameter items, so `role::*` names every one.
//!   - [`evaluator_role`]: the evaluator process ([`role::run_evaluator`]).
//!   - [`parameters`]: the first parameter fetch, the parameter stream, [`role::ParameterSlot`].
//!   - [`outbox`]: transition batches between the acting thread and replay, and their sender.
//!   - [`reporter`]: episode reports between the acting thread and the learner, and their reporter.
//!   - [`stats`]: the actor process's live counters ([`role::ActorStats`]).
//!   - `threads`: one-core pools for the acting and evaluating work, and panic messages.
//! - [`wire`]: conversions to the wire.
//! - [`error`]: [`Error`], a variant per kind of failure.

pub mod actor;
pub mod decision;
pub mod drive_test;
pub mod driver;
pub mod error;
pub mod evaluator;
pub mod evaluator_role;
pub mod layout;
pub mod nstep;
pub mod outbox;
pub mod parameters;
pub mod reporter;
pub mod role;
pub mod stats;
mod threads;
pub mod wire;

pub use actor::{Actor, ActorConfig};
pub use decision::DecisionBatch;
pub use drive_test::{DriveTestConfig, DriveTestReport, drive_test};
pub use driver::{Driver, IdmDriver, PolicyDriver};
pub use error::{Error, Result};
pub use evaluator::{Discrimination, EvalConfig, Evaluator, RoundResult, rollout, sort_by_delta};
pub use nstep::{Decision, NStepWriter};
