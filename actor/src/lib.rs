//! The acting side: road segments driven by a local copy of the policy set, or by any other driver.
//!
//! An [`Actor`] batches every vehicle of every segment it runs into one forward pass per decision,
//! adds Gaussian exploration noise, and turns each agent's decisions into N-step transitions. Judging
//! policies (evaluation rounds, the driving test, the evaluator process) is `genepi-qualify`'s job; it
//! drives with this crate's [`rollout`] and [`Driver`]s.
//!
//! # Layout
//! - [`actor`]: [`Actor`] and [`ActorConfig`].
//! - [`decision`]: [`DecisionBatch`], one batched decision over several segments (gather, act,
//!   scatter), for the actor, the evaluator, `genepi eval` and `genepi sim`; [`rollout`], noise-free
//!   episodes with a [`Driver`].
//! - [`nstep`]: the N-step writer.
//! - [`driver`]: who drives ([`Driver`]: the policy, IDM, or any other).
//! - [`layout`]: how agents spread over segments, and the segments of a run ([`layout::build_segments`]).
//! - Processes over gRPC, one job a module:
//!   - [`role`]: the actor process ([`role::run_actor`]: config, counters, the acting loop, shutdown).
//!   - [`parameters`]: the first parameter fetch, the parameter stream, [`parameters::ParameterSlot`],
//!     and [`parameters::subscribe`] (both, for any role that acts on the learner's parameters).
//!   - [`outbox`]: transition batches between the acting thread and replay, and their sender.
//!   - [`reporter`]: episode reports between the acting thread and the learner, and their reporter.
//!   - [`stats`]: the actor process's live counters ([`stats::ActorStats`]).
//!   - [`threads`]: the acting thread's one-core pool, and panic messages.
//! - [`wire`]: conversions to the wire.
//! - [`error`]: [`Error`], a variant per kind of failure.

pub mod actor;
pub mod decision;
pub mod driver;
pub mod error;
pub mod layout;
pub mod nstep;
pub mod outbox;
pub mod parameters;
pub mod reporter;
pub mod role;
pub mod stats;
pub mod threads;
pub mod wire;

pub use actor::{Actor, ActorConfig};
pub use decision::{DecisionBatch, rollout};
pub use driver::{Driver, IdmDriver, PolicyDriver};
pub use error::{Error, Result};
pub use nstep::{Decision, NStepWriter};
