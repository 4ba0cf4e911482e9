//! `genepi bench`: the figures of BENCHMARKS.md, measured and printed as tables.
//!
//! - `learner`: D4PG steps per second per thread count and batch size (fused step, optionally the
//!   autograd reference), the FLOPs of one step, and their rate against the machine's matmul peak.
//! - `actor`: agent decisions per second of one actor with the real policy and batched inference.
//! - `convergence`: the paper's Table 2 for this project (time and learner steps to convergence and to
//!   discrimination), one training run per row and seed.

use genepi_run::config::Config;
use crate::table::Table;
use anyhow::{Context, Result, bail};
use genepi_actor::Actor;
use genepi_learner::run::{Summary, utc_stamp};
use genepi_learner::{Learner, LearnerConfig, random_batch};
use genepi_policy::{NetworkConfig, PolicySet, Sharing};
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// `genepi bench <what>`.
#[derive(clap::Args, Debug, Clone)]
pub struct BenchArgs {
    /// What to measure.
    #[command(subcommand)]
    pub what: BenchWhat,
}

/// The benchmarks.
#[derive(clap::Subcommand, Debug, Clone)]
pub enum BenchWhat {
    /// Learner steps per second, FLOPs per step, share of the matmul peak, per thread count and batch.
    Learner(LearnerBenchArgs),
    /// Agent decisions per second of one actor process.
    Actor {
        /// Agents (spread over segments of at most 100).
        #[arg(long, value_delimiter = ',', default_value = "100,1000")]
        agents: Vec<usize>,
        /// Seconds per measurement.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
    },
    /// Time and learner steps to convergence and to discrimination, per agent count and sharing.
    Convergence(ConvergenceArgs),
    /// Policy service: actions per second (batches of 100) and single-driver Act latency, loopback.
    Policy {
        /// Seconds per measurement.
        #[arg(long, default_value_t = 3.0)]
        seconds: f64,
        /// Concurrent clients for the throughput measurement.
        #[arg(long, default_value_t = 4)]
        clients: usize,
    },
    /// Replay inserts and samples per second: in-process table, and one shard over loopback gRPC.
    Replay {
        /// Seconds per measurement.
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
    /// Load on a running shard (`genepi replay`): many concurrent insert streams, beside sample streams
    /// that ask for the most prefetch allowed and never read; measure the shard's memory meanwhile.
    ReplayLoad {
        /// The shard (`http://host:port`).
        #[arg(long)]
        target: String,
        /// Concurrent insert streams.
        #[arg(long, default_value_t = 1000)]
        streams: usize,
        /// Hostile sample streams (prefetch 64, batches of 1,024, never read).
        #[arg(long, default_value_t = 8)]
        hostile: usize,
        /// Seconds of load.
        #[arg(long, default_value_t = 60.0)]
        seconds: f64,
        /// Table to write.
        #[arg(long, default_value = "shared")]
        table: String,
    },
}

/// Flags of `genepi bench learner`.
#[derive(clap::Args, Debug, Clone)]
pub struct LearnerBenchArgs {
    /// Timed repeats (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub repeats: usize,
    /// Learner steps per repeat.
    #[arg(long, default_value_t = 200)]
    pub steps: usize,
    /// Learner threads (`learner.threads`), one row each.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    pub threads: Vec<usize>,
    /// Batch sizes, one row each (`32,64,128,256` gives the batch-size curve).
    #[arg(long, value_delimiter = ',', default_value = "64")]
    pub batch: Vec<usize>,
    /// Also measure the reference step on candle's autograd (`learner.fused = false`; one thread).
    #[arg(long)]
    pub autograd: bool,
}

/// Flags of `genepi bench convergence`.
#[derive(clap::Args, Debug, Clone)]
pub struct ConvergenceArgs {
    /// Agent counts of the `shared` rows.
    #[arg(long, value_delimiter = ',', default_value = "3,6,10,30,60,90")]
    pub agents: Vec<usize>,
    /// Seeds per `shared` row (1..=N).
    #[arg(long, default_value_t = 5)]
    pub seeds: u64,
    /// Agent counts of the `individual` rows (the flag alone, with no value: none).
    #[arg(long, value_delimiter = ',', num_args = 0.., default_value = "3,6,10")]
    pub individual_agents: Vec<usize>,
    /// Seeds per `individual` row.
    #[arg(long, default_value_t = 3)]
    pub individual_seeds: u64,
    /// Wall-clock cap per run, minutes.
    #[arg(long, default_value_t = 5.0)]
    pub cap_minutes: f64,
    /// Keep `shared` runs going until they discriminate (else stop at convergence).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub discrimination: bool,
    /// Keep `shared` runs going until they qualify (converged, discriminates, passes the driving test).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub qualification: bool,
    /// Where the runs and the tables go (default: runs/bench-convergence-<time>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// TOML config for everything else.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Runs `genepi bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchWhat::Learner(a) => learner(a),
        BenchWhat::Actor { agents, seconds } => actor(agents, *seconds),
        BenchWhat::Convergence(a) => convergence(a),
        BenchWhat::Replay { seconds } => crate::commands::bench_replay::run(*seconds),
        BenchWhat::Policy { seconds, clients } => crate::commands::bench_replay::policy(*seconds, *clients),
        BenchWhat::ReplayLoad { target, streams, hostile, seconds, table } => {
            crate::commands::bench_replay::load(target, *streams, *hostile, *seconds, table)
        }
    }
}

fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    let n = xs.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

/// Multiply-adds of one learner step at batch `b`: forward passes of the target actor and critic,
/// the actor, and the critic twice (on replayed and on policy actions); the critic-loss backward
/// (weight and input gradients), the actor-loss backward through the critic (input gradients) and
/// through the actor (weight and input gradients).
pub fn step_macs(net: &NetworkConfig, b: usize) -> f64 {
    let dense = |input: usize, out: usize| {
        (input * net.hidden + (net.layers - 1) * (net.hidden + input) * net.hidden + net.hidden * out) as f64
    };
    let a = dense(net.observation_dim, net.action_dim);
    let c = dense(net.observation_dim + net.action_dim, net.atoms);
    b as f64 * (4.0 * a + 6.0 * c)
}

/// Median steps/s of `repeats × steps` learner steps at batch `b` on a pool of `threads` threads.
fn learner_rate(fused: bool, threads: usize, b: usize, repeats: usize, steps: usize) -> Result<f64> {
    let batch = random_batch(b, 1);
    let cfg = LearnerConfig { fused, threads: Some(threads), batch_size: b, ..LearnerConfig::default() };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let mut rates = Vec::new();
    pool.install(|| -> Result<()> {
        let mut l = Learner::new(cfg, NetworkConfig::default(), Sharing::Shared, 10, 1)?;
        for _ in 0..50 {
            l.step(0, &batch, None)?;
        }
        for _ in 0..repeats {
            let t = Instant::now();
            for _ in 0..steps {
                l.step(0, &batch, None)?;
            }
            rates.push(steps as f64 / t.elapsed().as_secs_f64());
        }
        Ok(())
    })?;
    Ok(median(&mut rates))
}

fn learner(a: &LearnerBenchArgs) -> Result<()> {
    if a.threads.contains(&0) || a.batch.contains(&0) || a.repeats == 0 || a.steps == 0 {
        bail!("--threads, --batch, --repeats and --steps must be at least 1");
    }
    let net = NetworkConfig::default();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let peak = one.install(matmul_peak)?;
    let small = one.install(|| matmul_rate(64, 267, 256, 2000))?;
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
    let paths: &[bool] = if a.autograd { &[true, false] } else { &[true] };
    for &fused in paths {
        // The reference step's products are candle's, threaded by CANDLE_NUM_THREADS, not by the pool.
        let threads: &[usize] = if fused { &a.threads } else { &[1] };
        for &threads in threads {
            for &b in &a.batch {
                let sps = learner_rate(fused, threads, b, a.repeats, a.steps)?;
                let flops = 2.0 * step_macs(&net, b) * sps;
                t.row([
                    if fused { "fused" } else { "autograd" }.to_owned(),
                    threads.to_string(),
                    b.to_string(),
                    format!("{sps:.0}"),
                    format!("{:.2}", 1e3 / sps),
                    format!("{:.0}", sps * b as f64),
                    format!("{:.1}", flops / 1e9),
                    format!("{:.0} %", 100.0 * flops / (peak * threads as f64)),
                ]);
            }
        }
    }
    print!("{}", t.render());
    let mut f = Table::new(["figure", "value"]);
    f.row(["parameters (actor + critic)".to_owned(), format!("{}", net.actor_parameters() + net.critic_parameters())]);
    f.row(["FLOPs per step at batch 64".to_owned(), format!("{:.3} G", 2.0 * step_macs(&net, 64) / 1e9)]);
    f.row(["matmul peak, 1 thread (1024³)".to_owned(), format!("{:.1} GFLOP/s", peak / 1e9)]);
    f.row(["64×267·267×256 matmul alone".to_owned(), format!("{:.1} GFLOP/s", small / 1e9)]);
    print!("{}", f.render());
    Ok(())
}

/// FLOP/s of repeated `m×k · k×n` candle matmuls (median of 5).
fn matmul_rate(m: usize, k: usize, n: usize, reps: usize) -> Result<f64> {
    use candle_core::{Device, Tensor};
    let a = Tensor::rand(-1f32, 1.0, (m, k), &Device::Cpu)?;
    let b = Tensor::rand(-1f32, 1.0, (k, n), &Device::Cpu)?;
    let mut rates = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(a.matmul(&b)?);
        }
        rates.push(2.0 * (m * k * n * reps) as f64 / t.elapsed().as_secs_f64());
    }
    Ok(median(&mut rates))
}

/// The machine's single-thread matmul peak, as candle reaches it on a large square product.
fn matmul_peak() -> Result<f64> {
    matmul_rate(1024, 1024, 1024, 8)
}

fn actor(agents: &[usize], seconds: f64) -> Result<()> {
    let cfg = Config::default();
    let mut t = Table::new(["agents", "segments", "decisions/s", "µs per decision step"]);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    for &n in agents {
        let set = PolicySet::init(&cfg.network, Sharing::Shared, n, 1, &candle_core::Device::Cpu)?;
        let mut a = Actor::new(cfg.actor.clone(), &cfg.segment(), 0, n, set, 1)?;
        let (decisions, steps, dt) = pool.install(|| -> Result<(u64, u64, f64)> {
            for _ in 0..200 {
                a.step()?;
            }
            let (d0, start) = (a.decisions(), Instant::now());
            let mut steps = 0;
            while start.elapsed() < Duration::from_secs_f64(seconds) {
                a.step()?;
                for k in 0..a.policy().len() {
                    a.take_pending(k);
                }
                a.take_episodes();
                steps += 1;
            }
            Ok((a.decisions() - d0, steps, start.elapsed().as_secs_f64()))
        })?;
        t.row([
            n.to_string(),
            a.segments().len().to_string(),
            format!("{:.0}", decisions as f64 / dt),
            format!("{:.0}", 1e6 * dt / steps as f64),
        ]);
    }
    print!("{}", t.render());
    Ok(())
}

/// One row of the convergence table.
#[derive(Debug, Clone)]
struct Row {
    agents: usize,
    sharing: Sharing,
    runs: Vec<Summary>,
}

fn fmt_stat(mut xs: Vec<f64>, digits: usize) -> String {
    if xs.is_empty() {
        return "-".into();
    }
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let m = median(&mut xs);
    format!("{m:.digits$} [{lo:.digits$}–{hi:.digits$}]")
}

impl Row {
    fn cells(&self) -> Vec<String> {
        let n = self.runs.len();
        let conv: Vec<&Summary> = self.runs.iter().filter(|s| s.converged).collect();
        let disc: Vec<&Summary> = self.runs.iter().filter(|s| s.time_to_discrimination_s.is_some()).collect();
        let qual: Vec<&Summary> = self.runs.iter().filter(|s| s.time_to_qualification_s.is_some()).collect();
        vec![
            self.agents.to_string(),
            self.sharing.to_string(),
            format!("{}/{n}", conv.len()),
            fmt_stat(conv.iter().filter_map(|s| s.time_to_convergence_s).collect(), 1),
            fmt_stat(conv.iter().filter_map(|s| s.steps_to_convergence.map(|v| v as f64)).collect(), 0),
            format!("{}/{n}", disc.len()),
            fmt_stat(disc.iter().filter_map(|s| s.time_to_discrimination_s).collect(), 1),
            fmt_stat(disc.iter().filter_map(|s| s.steps_to_discrimination.map(|v| v as f64)).collect(), 0),
            format!("{}/{n}", qual.len()),
            fmt_stat(qual.iter().filter_map(|s| s.time_to_qualification_s).collect(), 1),
            fmt_stat(qual.iter().filter_map(|s| s.steps_to_qualification.map(|v| v as f64)).collect(), 0),
            fmt_stat(self.runs.iter().filter_map(|s| s.last_probe_braked_share.map(|v| 100.0 * v as f64)).collect(), 1),
            fmt_stat(
                self.runs.iter().filter_map(|s| s.last_probe_violation_share.map(|v| 100.0 * v as f64)).collect(),
                1,
            ),
        ]
    }
}

const HEADER: [&str; 13] = [
    "agents",
    "sharing",
    "converged",
    "convergence s, median [min–max]",
    "learner steps",
    "discriminated",
    "discrimination s, median [min–max]",
    "learner steps",
    "qualified",
    "qualification s, median [min–max]",
    "learner steps",
    "last probes braked %",
    "last monotonicity violations %",
];

fn convergence(a: &ConvergenceArgs) -> Result<()> {
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let base = Config::load_or_default(a.config.as_deref())?;
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/bench-convergence-{}", utc_stamp(secs))));
    std::fs::create_dir_all(&out).with_context(|| format!("creating --out {}", out.display()))?;
    let mut plan: Vec<(usize, Sharing, u64)> = Vec::new();
    for &n in &a.agents {
        plan.push((n, Sharing::Shared, a.seeds));
    }
    if a.individual_seeds > 0 {
        for &n in &a.individual_agents {
            plan.push((n, Sharing::Individual, a.individual_seeds));
        }
    }
    let mut rows = Vec::new();
    for (agents, sharing, seeds) in plan {
        let mut row = Row { agents, sharing, runs: Vec::new() };
        for seed in 1..=seeds {
            let mut cfg = base.clone();
            cfg.run.agents = agents;
            cfg.run.sharing = sharing;
            cfg.run.seed = seed;
            cfg.run.max_minutes = a.cap_minutes;
            cfg.run.stop_on_convergence = true;
            cfg.run.stop_on_discrimination = a.discrimination && sharing == Sharing::Shared;
            cfg.run.stop_on_qualification = a.qualification && sharing == Sharing::Shared;
            let dir = out.join(format!("{sharing}-{agents}a-s{seed}"));
            tracing::info!(agents, %sharing, seed, dir = %dir.display(), "benchmark run");
            let s = genepi_run::train(&cfg, &dir, |_| {})?;
            tracing::info!(
                converged = s.converged,
                time_to_convergence_s = ?s.time_to_convergence_s,
                time_to_discrimination_s = ?s.time_to_discrimination_s,
                "benchmark run done"
            );
            row.runs.push(s);
        }
        rows.push(row);
        let mut t = Table::new(HEADER);
        for r in &rows {
            t.row(r.cells());
        }
        std::fs::write(out.join("table.md"), t.markdown())?;
        let mut csv = String::from(
            "agents,sharing,seed,converged,time_to_convergence_s,steps_to_convergence,time_to_discrimination_s,steps_to_discrimination,time_to_qualification_s,steps_to_qualification,last_probe_braked_share,last_probe_violation_share,last_drive_collisions,wall_time_s,learner_steps\n",
        );
        for r in &rows {
            for s in &r.runs {
                let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.3}"));
                let u = |x: Option<u64>| x.map_or(String::new(), |v| v.to_string());
                let f = |x: Option<f32>| x.map_or(String::new(), |v| format!("{v:.4}"));
                csv.push_str(&format!(
                    "{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{}\n",
                    s.agents,
                    s.sharing,
                    s.seed,
                    s.converged,
                    o(s.time_to_convergence_s),
                    u(s.steps_to_convergence),
                    o(s.time_to_discrimination_s),
                    u(s.steps_to_discrimination),
                    o(s.time_to_qualification_s),
                    u(s.steps_to_qualification),
                    f(s.last_probe_braked_share),
                    f(s.last_probe_violation_share),
                    s.last_drive_collisions.map_or(String::new(), |c| c.to_string()),
                    s.wall_time_s,
                    s.learner_steps
                ));
            }
        }
        std::fs::write(out.join("table.csv"), csv)?;
    }
    let mut t = Table::new(HEADER);
    for r in &rows {
        t.row(r.cells());
    }
    print!("{}", t.render());
    println!("\nruns, table.md and table.csv in {}", out.display());
    Ok(())
}
