//! The `genepi` command line: every role of the system behind one binary.
//!
//! # Layout
//! - [`cli`]: the clap definitions (also used by tests that check deploy files against the parser).
//! - [`config`]: the run's TOML configuration.
//! - [`commands`]: one module per subcommand.
//! - [`train`]: the embedded trainer; [`run`]: its run folder.
//! - [`table`], [`plot`]: terminal tables and PNG figures.

pub mod cli;
pub mod commands;
pub mod config;
pub mod eval;
pub mod plot;
pub mod run;
pub mod shutdown;
pub mod table;
pub mod train;
