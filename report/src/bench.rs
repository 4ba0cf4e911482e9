//! The tables of `genepi bench`: learner steps per second with their FLOP rate, actor decisions per
//! second, the replay and policy services' rates, and the convergence table (the paper's Table 2 for this project: a row per agent count and
//! sharing with the runs' times and learner steps to each milestone).

use crate::table::Table;
use genepi_learner::summary::Summary;
use genepi_policy::NetworkConfig;
use genepi_proto::Milestone;
use genepi_run::bench::services::{Load, PolicyRates, ReplayRate};
use genepi_run::bench::{ActorRate, ConvergenceRow, step_macs};

/// One measured learner configuration.
#[derive(Debug, Clone, Copy)]
pub struct LearnerRate {
    /// The fused step (else the autograd reference).
    pub fused: bool,
    /// Threads of the step.
    pub threads: usize,
    /// Batch size.
    pub batch: usize,
    /// Median steps per second.
    pub steps_per_s: f64,
    /// Floating-point operations of one step.
    pub flops_per_step: f64,
}

/// A row per measured configuration, its FLOP rate against `peak` (one thread's matmul FLOP/s) times
/// its threads.
pub fn learner_table(rates: &[LearnerRate], peak: f64) -> Table {
    let mut t = Table::new([
        "step",
        "threads",
        "batch",
        "steps/s",
        "ms per step",
        "transitions/s",
        "GFLOP/s",
        "share of peak (threads × 1-thread)",
    ]);
    for r in rates {
        let flops = r.flops_per_step * r.steps_per_s;
        t.row([
            if r.fused { "fused" } else { "autograd" }.to_owned(),
            r.threads.to_string(),
            r.batch.to_string(),
            format!("{:.0}", r.steps_per_s),
            format!("{:.2}", 1e3 / r.steps_per_s),
            format!("{:.0}", r.steps_per_s * r.batch as f64),
            format!("{:.1}", flops / 1e9),
            format!("{:.0} %", 100.0 * flops / (peak * r.threads as f64)),
        ]);
    }
    t
}

/// The network's size and cost beside the machine's matmul rates (`peak`: 1024³, `small`: the
/// learner's first layer at batch 64, both one thread, FLOP/s).
pub fn learner_figures(net: &NetworkConfig, peak: f64, small: f64) -> Table {
    let mut f = Table::new(["figure", "value"]);
    f.row(["parameters (actor + critic)".to_owned(), format!("{}", net.actor_parameters() + net.critic_parameters())]);
    f.row(["FLOPs per step at batch 64".to_owned(), format!("{:.3} G", 2.0 * step_macs(net, 64) / 1e9)]);
    f.row(["matmul peak, 1 thread (1024³)".to_owned(), format!("{:.1} GFLOP/s", peak / 1e9)]);
    f.row(["64×267·267×256 matmul alone".to_owned(), format!("{:.1} GFLOP/s", small / 1e9)]);
    f
}

/// A row per actor size: `(agents, its rate)`.
pub fn actor_table(rates: &[(usize, ActorRate)]) -> Table {
    Table::new(["agents", "segments", "decisions/s", "µs per decision step"]).with_rows(rates, |(n, r)| {
        [n.to_string(), r.segments.to_string(), format!("{:.0}", r.decisions_per_s), format!("{:.0}", r.us_per_step)]
    })
}

fn fmt_stat(mut xs: Vec<f64>, digits: usize) -> String {
    if xs.is_empty() {
        return "-".into();
    }
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let m = genepi_run::bench::median(&mut xs);
    format!("{m:.digits$} [{lo:.digits$}–{hi:.digits$}]")
}

fn cells(row: &ConvergenceRow) -> Vec<String> {
    let n = row.runs.len();
    let conv: Vec<&Summary> = row.runs.iter().filter(|s| s.converged).collect();
    let disc: Vec<&Summary> = row.runs.iter().filter(|s| s.time_to_discrimination_s.is_some()).collect();
    let qual: Vec<&Summary> = row.runs.iter().filter(|s| s.time_to_qualification_s.is_some()).collect();
    vec![
        row.agents.to_string(),
        row.sharing.to_string(),
        format!("{}/{n}", conv.len()),
        fmt_stat(conv.iter().filter_map(|s| s.time_to_convergence_s).collect(), 1),
        fmt_stat(conv.iter().filter_map(|s| s.steps_to_convergence.map(|v| v as f64)).collect(), 0),
        format!("{}/{n}", disc.len()),
        fmt_stat(disc.iter().filter_map(|s| s.time_to_discrimination_s).collect(), 1),
        fmt_stat(disc.iter().filter_map(|s| s.steps_to_discrimination.map(|v| v as f64)).collect(), 0),
        format!("{}/{n}", qual.len()),
        fmt_stat(qual.iter().filter_map(|s| s.time_to_qualification_s).collect(), 1),
        fmt_stat(qual.iter().filter_map(|s| s.steps_to_qualification.map(|v| v as f64)).collect(), 0),
        fmt_stat(row.runs.iter().filter_map(|s| s.last_probe_braked_share.map(|v| 100.0 * v as f64)).collect(), 1),
        fmt_stat(row.runs.iter().filter_map(|s| s.last_probe_violation_share.map(|v| 100.0 * v as f64)).collect(), 1),
    ]
}

const HEADER: [&str; 13] = [
    "agents",
    "sharing",
    Milestone::Converged.name(),
    "convergence s, median [min–max]",
    "learner steps",
    Milestone::Discriminated.name(),
    "discrimination s, median [min–max]",
    "learner steps",
    Milestone::Qualified.name(),
    "qualification s, median [min–max]",
    "learner steps",
    "last probes braked %",
    "last monotonicity violations %",
];

/// The convergence table of `rows`.
pub fn convergence_table(rows: &[ConvergenceRow]) -> Table {
    Table::new(HEADER).with_rows(rows, cells)
}

/// Replay's rates per path and operation.
pub fn replay_table(rates: &[ReplayRate]) -> Table {
    Table::new(["path", "operation", "rate"]).with_rows(rates, |r| {
        let rate = if r.batches {
            format!("{:.1} k batches/s", r.per_second / 1e3)
        } else {
            format!("{:.2} M transitions/s", r.per_second / 1e6)
        };
        [r.path.to_owned(), r.operation.clone(), rate]
    })
}

/// The policy service's latency and throughput.
pub fn policy_table(r: &PolicyRates) -> Table {
    Table::new(["measurement", "value"]).with_rows(
        [
            ("single-driver Act, p50".to_owned(), format!("{:.0} µs", r.p50_us)),
            ("single-driver Act, p99".to_owned(), format!("{:.0} µs", r.p99_us)),
            ("single-driver Act, calls/s (one client)".to_owned(), format!("{:.0}", r.calls_per_second)),
            (format!("actions/s, batches of 100, {} clients", r.clients), format!("{:.0}", r.actions_per_second)),
        ],
        |(k, v)| [k, v],
    )
}

/// A load run on a shard: `streams` insert streams for `seconds`.
pub fn load_table(l: &Load, streams: usize, seconds: f64) -> Table {
    Table::new(["measurement", "value"]).with_rows(
        [
            ("insert streams", streams.to_string()),
            ("transitions stored", l.stored.to_string()),
            ("transitions/s", format!("{:.0}", l.stored as f64 / seconds)),
            ("insert calls refused or failed", l.failed.to_string()),
            ("hostile sample streams held open", l.hostile_held.to_string()),
            ("hostile sample streams refused", l.hostile_refused.to_string()),
        ],
        |(k, v)| [k.to_owned(), v],
    )
}
