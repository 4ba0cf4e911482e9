//! genepi's integration tests, as one test binary (one link instead of one per file): every service
//! on loopback or in-process channels, the `genepi` binary itself, the deploy files against the CLI's
//! parser, and seeded learning runs. `cargo test --workspace --release -- NAME` runs the tests whose path
//! contains NAME (`access::`, `distributed::`…).

mod access;
mod build;
mod commands;
mod common;
mod deploy;
mod distributed;
mod hardening;
mod launch_plan;
mod learning;
mod metrics;
mod policy_service;
mod replay_service;
mod run_folder;
mod sim_command;
mod traffic;
mod transitions;
