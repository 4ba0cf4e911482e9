//! The `genepi` command line: every role of the system behind one binary. It parses flags and calls
//! the assembly layer ([`genepi_run`]: the run config, its plan, the in-process runner, launch,
//! metrics); nothing here decides how a run is put together.
//!
//! # Layout
//! - [`cli`]: the clap definitions (also used by tests that check deploy files against the parser).
//! - [`commands`]: one module per subcommand.
//! - [`access`]: the token and TLS flags; [`flags`]: listen addresses and `--metrics-listen`.
//! - [`eval`]: the scenarios of `genepi eval` (the road's, a ring, a platoon); the episodes and readings
//!   are `genepi_qualify::readings`, the lanes `genepi_traffic::lanes`.
//! - [`run_flags`]: the training flags `train`, `launch` and `learner` share, and the end-of-run summary.
//!
//! What the commands print and draw (tables, figures, the live line of `genepi train`) is
//! [`genepi_report`]'s.

pub mod access;
pub mod cli;
pub mod commands;
pub mod eval;
pub mod flags;
pub mod run_flags;
