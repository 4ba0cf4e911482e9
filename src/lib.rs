//! The `genepi` command line: every role of the system behind one binary.
//!
//! # Layout
//! - [`cli`]: the clap definitions (also used by tests that check deploy files against the parser).
//! - [`config`]: the run's TOML configuration.
//! - [`commands`]: one module per subcommand.
//! - [`train`]: the embedded trainer (every role in one process over in-process gRPC), and the
//!   deterministic lockstep harness; [`roles`]: the run config turned into role configs.
//! - [`eval`]: recorded noise-free episodes for `genepi eval`.
//! - [`table`], [`plot`]: terminal tables and PNG figures.

pub mod access;
pub mod cli;
pub mod commands;
pub mod config;
pub mod eval;
pub mod logging;
pub mod metrics;
pub mod plot;
pub mod roles;
pub mod shutdown;
pub mod table;
pub mod train;
