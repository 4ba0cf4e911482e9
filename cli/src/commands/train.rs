//! `genepi train`: trains the shared policy (or the per-agent baseline) in one process and writes a run
//! folder.

use crate::run_flags::{TrainArgs, config_and_folder};
use anyhow::Result;
use genepi_report::progress::{Display, Goals};
use std::path::PathBuf;

/// Flags of `genepi train`: the training flags and metrics.
#[derive(clap::Args, Debug, Clone)]
pub struct TrainCommand {
    /// The training flags.
    #[command(flatten)]
    pub train: TrainArgs,
    /// Prometheus metrics of every role, on one endpoint.
    #[command(flatten)]
    pub metrics: crate::flags::MetricsArgs,
    /// Replace the run that `--out` already holds (without it, such a folder is refused).
    #[arg(long)]
    pub overwrite: bool,
    /// Continue the run in this folder where its checkpoints left it (the learner at the same step and
    /// version, replay with its tables), appending to its metrics.csv; its config.toml is the config
    /// (flags still override it).
    #[arg(long, value_name = "RUN", conflicts_with_all = ["out", "config", "overwrite"])]
    pub resume: Option<PathBuf>,
    /// Seconds between the learner's and replay's checkpoints in the run folder (what `--resume`
    /// continues from; a run killed before its first one cannot be resumed).
    #[arg(long, default_value_t = genepi_run::plan::CHECKPOINT_EVERY_S)]
    pub checkpoint_every_s: f64,
}

/// Runs `genepi train`.
pub fn run(cmd: &TrainCommand) -> Result<()> {
    let args = &cmd.train;
    let (cfg, out) = config_and_folder(args, cmd.resume.as_deref(), cmd.overwrite)?;
    if !(cmd.checkpoint_every_s.is_finite() && cmd.checkpoint_every_s > 0.0) {
        anyhow::bail!("--checkpoint-every-s {}: must be a positive number of seconds", cmd.checkpoint_every_s);
    }
    let resume = cmd.resume.is_some();
    tracing::info!(agents = cfg.run.agents, sharing = %cfg.run.sharing, seed = cfg.run.seed, out = %out.display(), resume, "training");
    let mut display = Display::new(Goals::of(&cfg), args.quiet);
    let opts = genepi_run::TrainOptions {
        metrics: cmd.metrics.metrics_listen,
        checkpoint_every_s: Some(cmd.checkpoint_every_s),
        resume,
        stop_on_signal: true,
    };
    let summary = genepi_run::train_with(&cfg, &out, &opts, |p| display.update(p))?;
    display.finish();
    print!("{}", genepi_report::summary::text(&out, &summary));
    Ok(())
}
