//! `genepi bench replay`, `policy` and `replay-load`: the measurements of
//! [`genepi_run::bench::services`], as tables.

use anyhow::Result;
use genepi_report::table::Table as TextTable;
use genepi_run::bench::services;

/// `genepi bench replay`: transitions inserted and batches of 64 sampled per second, in-process and over
/// loopback gRPC with one shard (100-byte transitions: 11 + 1 + 1 + 1 + 11 floats, ids).
pub fn run(seconds: f64) -> Result<()> {
    let mut t = TextTable::new(["path", "operation", "rate"]);
    for r in services::replay(seconds)? {
        let rate = if r.batches {
            format!("{:.1} k batches/s", r.per_second / 1e3)
        } else {
            format!("{:.2} M transitions/s", r.per_second / 1e6)
        };
        t.row([r.path.to_owned(), r.operation, rate]);
    }
    print!("{}", t.render());
    Ok(())
}

/// `genepi bench policy`: the policy service's latency and throughput on loopback.
pub fn policy(seconds: f64, clients: usize) -> Result<()> {
    let r = services::policy(seconds, clients)?;
    let mut t = TextTable::new(["measurement", "value"]);
    t.row(["single-driver Act, p50".to_owned(), format!("{:.0} µs", r.p50_us)]);
    t.row(["single-driver Act, p99".to_owned(), format!("{:.0} µs", r.p99_us)]);
    t.row(["single-driver Act, calls/s (one client)".to_owned(), format!("{:.0}", r.calls_per_second)]);
    t.row([format!("actions/s, batches of 100, {} clients", r.clients), format!("{:.0}", r.actions_per_second)]);
    print!("{}", t.render());
    Ok(())
}

/// `genepi bench replay-load`: many insert streams beside hostile readers on a running shard.
pub fn load(target: &str, streams: usize, hostile: usize, seconds: f64, table: &str) -> Result<()> {
    let l = services::replay_load(target, streams, hostile, seconds, table)?;
    let mut out = TextTable::new(["measurement", "value"]);
    out.row(["insert streams".to_owned(), streams.to_string()]);
    out.row(["transitions stored".to_owned(), l.stored.to_string()]);
    out.row(["transitions/s".to_owned(), format!("{:.0}", l.stored as f64 / seconds)]);
    out.row(["insert calls refused or failed".to_owned(), l.failed.to_string()]);
    out.row(["hostile sample streams held open".to_owned(), l.hostile_held.to_string()]);
    out.row(["hostile sample streams refused".to_owned(), l.hostile_refused.to_string()]);
    print!("{}", out.render());
    Ok(())
}
