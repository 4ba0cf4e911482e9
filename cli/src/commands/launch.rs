//! `genepi launch`: the run's plan as supervised local processes ([`genepi_run::launch`]).

use crate::run_flags::{TrainArgs, config_and_folder};
use anyhow::{Result, bail};
use genepi_run::launch::{self, LaunchOptions};
use std::path::PathBuf;

/// Flags of `genepi launch`.
#[derive(clap::Args, Debug, Clone)]
pub struct LaunchArgs {
    /// Actor processes (agents split evenly).
    #[arg(long, default_value_t = 1)]
    pub actors: usize,
    /// Replay shard processes.
    #[arg(long, default_value_t = 1)]
    pub shards: usize,
    /// Restarts of one child (shard, learner, evaluator or actor) before it is given up.
    #[arg(long, default_value_t = 5)]
    pub max_restarts: u32,
    /// Seconds between the learner's and the shards' checkpoints (what a restarted one resumes from).
    #[arg(long, default_value_t = 30.0)]
    pub checkpoint_every_s: f64,
    /// Seconds the processes get to stop cleanly before they are killed.
    #[arg(long, default_value_t = 15.0)]
    pub grace_s: f64,
    /// Prometheus metrics for every child on 127.0.0.1 from this port up: the learner on it, the
    /// evaluator on the next, then the shards, then the actors.
    #[arg(long)]
    pub metrics_base_port: Option<u16>,
    /// Replace the run that `--out` already holds (without it, such a folder is refused).
    #[arg(long)]
    pub overwrite: bool,
    /// Continue the run in this folder where its checkpoints left it (as `train --resume`); its
    /// config.toml is the config (flags still override it).
    #[arg(long, value_name = "RUN", conflicts_with_all = ["out", "config", "overwrite"])]
    pub resume: Option<PathBuf>,
    /// The training flags (as for `genepi train`).
    #[command(flatten)]
    pub train: TrainArgs,
}

/// Runs `genepi launch`.
pub fn run(args: &LaunchArgs) -> Result<()> {
    let (mut cfg, out) = config_and_folder(&args.train, args.resume.as_deref(), args.overwrite)?;
    if args.actors == 0 || args.actors > cfg.run.agents {
        bail!("--actors must be between 1 and the {} agents", cfg.run.agents);
    }
    if args.shards == 0 {
        bail!("--shards must be at least 1");
    }
    (cfg.run.actors, cfg.run.shards) = (args.actors, args.shards);
    let opts = options(args, out, std::env::current_exe()?);
    match launch::run(&genepi_run::plan(&cfg)?, &opts) {
        Ok(s) => {
            print!("{}", genepi_report::summary::text(&opts.out, &s));
            Ok(())
        }
        Err(e) => {
            eprintln!("launch: {e}");
            Err(e.into())
        }
    }
}

/// The launch options of `args`, writing to `out` and starting `exe`.
pub fn options(args: &LaunchArgs, out: PathBuf, exe: PathBuf) -> LaunchOptions {
    LaunchOptions {
        exe,
        out,
        max_restarts: args.max_restarts,
        checkpoint_every_s: args.checkpoint_every_s,
        grace_s: args.grace_s,
        metrics_base_port: args.metrics_base_port,
        resume: args.resume.is_some(),
    }
}
