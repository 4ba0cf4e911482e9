//! Judging policies: whether a driver converged, discriminates its motivations and is qualified.
//!
//! The [`Evaluator`] runs noise-free rounds on fixed seeds (convergence) and the discrimination checks
//! (docs/ROAD.md); the driving test ([`drive_test()`]: state probes and closed-loop cases, docs/DRIVING.md)
//! judges any [`genepi_actor::Driver`]. The evaluator process ([`role::run_evaluator`]) follows the
//! learner's parameters, judges every few seconds and reports to the learner, which judges the figures
//! again by the same rules ([`genepi_proto::Milestone::converges`], `discriminates`, `qualifies`). Episodes
//! are driven with the acting side's one rollout ([`genepi_actor::rollout`]); nothing here writes to
//! replay.
//!
//! # Layout
//! - [`evaluator`]: [`Evaluator`], [`EvalConfig`], [`RoundResult`], [`Discrimination`], and "ordered as δ"
//!   ([`sort_by_delta`], [`evaluator::ordered_as`]).
//! - [`drive_test`]: the battery ([`DriveTestConfig`], [`DriveTestReport`], [`drive_test()`]), with the
//!   state probes and the closed-loop cases in modules of their own.
//! - [`readings`]: recorded episodes and their CSV files (`genepi sim` and `genepi eval` record through
//!   [`readings::run_episode`]), the episodes of a scenario `genepi eval` drives ([`readings::evaluate`])
//!   and the readings it prints (risk, queue, the IDM reference).
//! - [`role`]: the evaluator process ([`role::run_evaluator`], its config and counters).
//! - [`wire`]: an evaluation round on the wire.
//! - [`threads`]: the evaluator's one thread.
//! - [`error`]: [`Error`], a variant per kind of failure.

pub mod drive_test;
pub mod error;
pub mod evaluator;
pub mod readings;
pub mod role;
pub mod threads;
pub mod wire;

pub use drive_test::{DriveTestConfig, DriveTestReport, drive_test};
pub use error::{Error, Result};
pub use evaluator::{Discrimination, EvalConfig, Evaluator, RoundResult, sort_by_delta};
