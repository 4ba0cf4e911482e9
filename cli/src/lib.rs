//! The `genepi` command line: every role of the system behind one binary. It parses flags and calls
//! the assembly layer ([`genepi_run`]: the run config, its plan, the in-process runner, launch,
//! metrics); nothing here decides how a run is put together.
//!
//! # Layout
//! - [`cli`]: the clap definitions (also used by tests that check deploy files against the parser).
//! - [`commands`]: one module per subcommand.
//! - [`access`]: the token and TLS flags; [`flags`]: listen addresses and `--metrics-listen`;
//!   [`logging`]: log set-up.
//! - [`eval`]: recorded noise-free episodes for `genepi eval`, its scenarios (the road's, a ring, a platoon) and
//!   the road a saved policy was trained on.
//! - [`table`], [`plot`]: terminal tables and PNG figures; [`progress`]: the live line of `genepi train`.

pub mod access;
pub mod cli;
pub mod commands;
pub mod eval;
pub mod flags;
pub mod logging;
pub mod plot;
pub mod progress;
pub mod table;
