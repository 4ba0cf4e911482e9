//! `genepi train`: trains the shared policy (or the per-agent baseline) in one process and writes a run
//! folder.

use crate::run_flags::{TrainArgs, config_and_folder};
use anyhow::Result;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Duration;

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
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new_spinner() };
    bar.set_style(ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}").expect("a valid template"));
    bar.enable_steady_tick(Duration::from_millis(200));
    let mut watch = genepi_report::progress::Watch::new(genepi_report::progress::Goals::of(&cfg));
    let mut last = 0.0;
    let mut last_log = 0.0;
    let quiet = args.quiet || bar.is_hidden();
    let opts = genepi_run::TrainOptions {
        metrics: cmd.metrics.metrics_listen,
        checkpoint_every_s: Some(cmd.checkpoint_every_s),
        resume,
        stop_on_signal: true,
    };
    let summary = genepi_run::train_with(&cfg, &out, &opts, |p| {
        if p.elapsed_s - last >= 1.0 || last == 0.0 {
            last = p.elapsed_s;
            let msg = watch.line(p);
            if quiet && p.elapsed_s - last_log >= 10.0 {
                tracing::info!("{}", genepi_report::progress::one_line(&msg));
                last_log = p.elapsed_s;
            }
            bar.set_message(msg);
        }
    })?;
    bar.finish_and_clear();
    print!("{}", genepi_report::summary::text(&out, &summary));
    Ok(())
}
