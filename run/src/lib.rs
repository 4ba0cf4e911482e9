//! The assembly layer: how one run config becomes the running system, in the spirit of Acme's
//! builders and linkerd's `app` crate. No argument parsing here: the `genepi` command line parses its
//! flags into a [`Config`] and calls this crate.
//!
//! # Layout
//! - [`access`]: a role's tokens from its flags and a tokens file, and the one a client presents.
//! - [`config`]: the run's TOML configuration, [`Config`], and its validation.
//! - [`plan`]: [`plan()`], the only place role configs, seeds and defaults come from ([`RunPlan`]).
//! - [`embedded`]: the in-process runner (`genepi train`): every part of a plan in one process over
//!   in-process gRPC; tests reuse it instead of their own start-up code.
//! - [`folder`]: where a run writes (a fresh folder never replacing a run silently) and what it must
//!   hold to be resumed; where a learner role checkpoints and whether it resumes.
//! - [`lockstep`]: the deterministic trainer (actor and learner taking turns on one thread).
//! - [`roles`]: a learner, actor or evaluator as a process of its own (`genepi learner`, `actor`,
//!   `evaluator`): its runtime, peers over TCP, metrics, signals.
//! - [`launch`]: the same plan as supervised local processes (`genepi launch`): command lines,
//!   tokens, restarts.
//! - [`health`]: whether a role is serving (`genepi health`), the target from a URL or the container's
//!   environment.
//! - [`metrics`]: the Prometheus registry, its HTTP endpoint and every role's [`metrics::sources`].
//! - [`bench`]: the measurements behind `genepi bench`, and a bench folder's runs read back (`genepi report`).
//! - [`error`]: the errors of this crate, by kind.
//! - [`runtime`], [`shutdown`], [`logging`]: the one runtime builder, SIGINT/SIGTERM, and every
//!   process's log lines (its role and id on each, text or JSON).

pub mod access;
pub mod bench;
pub mod config;
pub mod embedded;
pub mod error;
pub mod folder;
pub mod health;
pub mod launch;
pub mod lockstep;
pub mod logging;
pub mod metrics;
pub mod plan;
pub mod roles;
pub mod runtime;
pub mod shutdown;

pub use config::Config;
pub use embedded::{Progress, TrainOptions, train, train_with};
pub use error::{Error, Result};
pub use lockstep::{lockstep, lockstep_until};
pub use plan::{RunPlan, plan};
