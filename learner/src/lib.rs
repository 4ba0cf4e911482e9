//! The D4PG learner with parameter sharing (`docs/ALGORITHM.md`).
//!
//! [`Learner::step`] is one update of one policy: the categorical target projection, the
//! cross-entropy critic loss, the actor loss through the critic with the pre-tanh penalty, Adam with
//! global gradient-norm clipping, and periodic target copies. With `individual` sharing the caller
//! goes round-robin over the agents' policies ([`Learner::next_policy`]).
//!
//! # Layout
//! - [`config`]: the hyper-parameters, [`LearnerConfig`].
//! - [`projection`]: the C51 projection.
//! - [`adam`]: fused in-place Adam with clipping.
//! - [`role`]: the learner as a process role (services, samplers, the stop decision); its thread in
//!   `thread`, its run folder in [`folder`] (rows, milestone policies, the final files).
//! - [`service`]: the `Learner` gRPC service; [`shared`]: what the role's parts share (parameter hub,
//!   counters, run record).
//! - [`accounting`]: every actor life's account of its transitions, reconciled with the shards'
//!   holdings into the run folder's `accounting.json` (`genepi audit`).
//! - [`summary`]: `summary.json` ([`summary::Summary`], [`summary::StopReason`]); [`metrics_csv`]: the one
//!   `metrics.csv` schema, its writer and reader; [`tensorboard`]: the TensorBoard event files;
//!   [`checkpoint`]: continuing a run.
//! - [`learner`]: the step itself, [`Learner`] and [`StepMetrics`]; the reference step on candle's
//!   autograd lives there too.
//! - `fused`: the default step without autograd, in two halves (critic, actor) that can run on two
//!   threads; [`dense`]: its D2RL forward and backward passes on preallocated buffers.

pub mod accounting;
pub mod adam;
pub mod checkpoint;
pub mod config;
pub mod dense;
pub mod error;
pub mod folder;
mod fused;
pub mod learner;
pub mod metrics_csv;
pub mod projection;
pub mod reports;
pub mod role;
pub mod service;
pub mod shared;
pub mod summary;
pub mod tensorboard;
mod thread;

pub use config::{LearnerConfig, MonotonicityConfig};
pub use error::{Error, Result};
pub use learner::{Learner, LearnerCounters, PolicyState, StepMetrics, random_batch};

#[cfg(test)]
mod tests;
