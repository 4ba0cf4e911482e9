//! `genepi bench replay`, `policy` and `replay-load`: the measurements of
//! [`genepi_run::bench::services`], as tables.

use anyhow::Result;
use genepi_report::bench::{load_table, policy_table, replay_table};
use genepi_run::bench::services;

/// `genepi bench replay`: transitions inserted and batches of 64 sampled per second, in-process and over
/// loopback gRPC with one shard (100-byte transitions: 11 + 1 + 1 + 1 + 11 floats, ids).
pub fn run(seconds: f64) -> Result<()> {
    print!("{}", replay_table(&services::replay(seconds)?).render());
    Ok(())
}

/// `genepi bench policy`: the policy service's latency and throughput on loopback.
pub fn policy(seconds: f64, clients: usize) -> Result<()> {
    print!("{}", policy_table(&services::policy(seconds, clients)?).render());
    Ok(())
}

/// `genepi bench replay-load`: many insert streams beside hostile readers on a running shard.
pub fn load(target: &str, streams: usize, hostile: usize, seconds: f64, table: &str) -> Result<()> {
    let l = services::replay_load(target, streams, hostile, seconds, table)?;
    print!("{}", load_table(&l, streams, seconds).render());
    Ok(())
}
