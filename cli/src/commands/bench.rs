//! `genepi bench`: the figures of BENCHMARKS.md, measured and printed as tables.
//!
//! - `learner`: D4PG steps per second per thread count and batch size (fused step, optionally the
//!   autograd reference), the FLOPs of one step, and their rate against the machine's matmul peak.
//! - `actor`: agent decisions per second of one actor with the real policy and batched inference.
//! - `convergence`: the paper's Table 2 for this project (time and learner steps to convergence and to
//!   discrimination), one training run per row and seed.
//! - `replay`, `policy`, `replay-load`: the services' figures ([`genepi_run::bench::services`]).

use anyhow::{Result, bail};
use genepi_policy::NetworkConfig;
use genepi_report::bench::{
    LearnerRate, actor_table, convergence_table, learner_figures, learner_table, load_table, policy_table, replay_table,
};
use genepi_report::out::OutDir;
use genepi_run::bench::{self, learner_rate, matmul_peak, matmul_rate, services, step_macs};
use genepi_run::config::Config;
use std::path::PathBuf;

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
    /// The defaults the config starts from: `default` (the qualified driver) or `paper` (Table 2's setup).
    #[arg(long, value_parser = clap::builder::ValueParser::new(str::parse::<genepi_run::config::Profile>))]
    pub profile: Option<genepi_run::config::Profile>,
}

/// Runs `genepi bench`.
pub fn run(args: &BenchArgs) -> Result<()> {
    match &args.what {
        BenchWhat::Learner(a) => learner(a),
        BenchWhat::Actor { agents, seconds } => actor(agents, *seconds),
        BenchWhat::Convergence(a) => convergence(a),
        BenchWhat::Replay { seconds } => replay(*seconds),
        BenchWhat::Policy { seconds, clients } => policy(*seconds, *clients),
        BenchWhat::ReplayLoad { target, streams, hostile, seconds, table } => {
            replay_load(target, *streams, *hostile, *seconds, table)
        }
    }
}

fn learner(a: &LearnerBenchArgs) -> Result<()> {
    if a.threads.contains(&0) || a.batch.contains(&0) || a.repeats == 0 || a.steps == 0 {
        bail!("--threads, --batch, --repeats and --steps must be at least 1");
    }
    let net = NetworkConfig::default();
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let peak = one.install(matmul_peak)?;
    let small = one.install(|| matmul_rate(64, 267, 256, 2000))?;
    let mut rates = Vec::new();
    let paths: &[bool] = if a.autograd { &[true, false] } else { &[true] };
    for &fused in paths {
        // The reference step's products are candle's, threaded by CANDLE_NUM_THREADS, not by the pool.
        let threads: &[usize] = if fused { &a.threads } else { &[1] };
        for &threads in threads {
            for &batch in &a.batch {
                let steps_per_s = learner_rate(fused, threads, batch, a.repeats, a.steps)?;
                rates.push(LearnerRate {
                    fused,
                    threads,
                    batch,
                    steps_per_s,
                    flops_per_step: 2.0 * step_macs(&net, batch),
                });
            }
        }
    }
    print!("{}", learner_table(&rates, peak).render());
    print!("{}", learner_figures(&net, peak, small).render());
    Ok(())
}

fn actor(agents: &[usize], seconds: f64) -> Result<()> {
    let rates = agents.iter().map(|&n| Ok((n, bench::actor_rate(n, seconds)?))).collect::<Result<Vec<_>>>()?;
    print!("{}", actor_table(&rates).render());
    Ok(())
}

fn convergence(a: &ConvergenceArgs) -> Result<()> {
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    let base = Config::load_or_default(a.config.as_deref(), a.profile)?;
    let out = OutDir::create(&a.out.clone().unwrap_or_else(bench::default_convergence_folder), "--out")?;
    let plan = bench::convergence_plan(&a.agents, a.seeds, &a.individual_agents, a.individual_seeds);
    let stop = bench::Milestones { discrimination: a.discrimination, qualification: a.qualification };
    let rows = bench::convergence(&base, &plan, a.cap_minutes, stop, out.path(), |rows| -> Result<()> {
        out.write("table.md", convergence_table(rows).markdown())?;
        Ok(out.write("table.csv", bench::summaries_csv(&rows.iter().flat_map(|r| &r.runs).collect::<Vec<_>>()))?)
    })?;
    print!("{}", convergence_table(&rows).render());
    println!("\nruns, table.md and table.csv in {}", out.path().display());
    Ok(())
}

/// `genepi bench replay`: transitions inserted and batches of 64 sampled per second, in-process and over
/// loopback gRPC with one shard (100-byte transitions: 11 + 1 + 1 + 1 + 11 floats, ids).
fn replay(seconds: f64) -> Result<()> {
    print!("{}", replay_table(&services::replay(seconds)?).render());
    Ok(())
}

/// `genepi bench policy`: the policy service's latency and throughput on loopback.
fn policy(seconds: f64, clients: usize) -> Result<()> {
    print!("{}", policy_table(&services::policy(seconds, clients)?).render());
    Ok(())
}

/// `genepi bench replay-load`: many insert streams beside hostile readers on a running shard.
fn replay_load(target: &str, streams: usize, hostile: usize, seconds: f64, table: &str) -> Result<()> {
    let l = services::replay_load(target, streams, hostile, seconds, table)?;
    print!("{}", load_table(&l, streams, seconds).render());
    Ok(())
}
