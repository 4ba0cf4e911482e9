//! `genepi train`: trains the shared policy (or the per-agent baseline) in one process and writes a run
//! folder.

use anyhow::Result;
use genepi_learner::run::fresh_run_dir;
use genepi_policy::Sharing;
use genepi_run::config::Config;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Duration;

/// Flags of `genepi train` (each overrides the TOML config).
#[derive(clap::Args, Debug, Clone, Default)]
pub struct TrainArgs {
    /// Learning agents (default 10).
    #[arg(long)]
    pub agents: Option<usize>,
    /// `shared` (GENEPI, default) or `individual` (one policy per agent).
    #[arg(long)]
    pub sharing: Option<Sharing>,
    /// Seed of every draw (default 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Wall-clock limit in minutes (default 10).
    #[arg(long, allow_negative_numbers = true)]
    pub max_minutes: Option<f64>,
    /// Seconds between evaluation rounds (default 5).
    #[arg(long, allow_negative_numbers = true)]
    pub eval_every_s: Option<f64>,
    /// Run folder (default: a fresh folder under runs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// TOML config for everything else.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The defaults the config starts from: `default` (the qualified driver) or `paper` (Table 2's setup).
    #[arg(long, env = "GENEPI_PROFILE", value_parser = clap::builder::ValueParser::new(str::parse::<genepi_run::config::Profile>))]
    pub profile: Option<genepi_run::config::Profile>,
    /// Stop at the first passing evaluation round (the paper's criterion) instead of at qualification.
    #[arg(long, alias = "stop-on-converge", conflicts_with_all = ["stop_on_discrimination", "stop_on_qualification"])]
    pub stop_on_convergence: bool,
    /// Stop once the policy also discriminates motivations (docs/ROAD.md) instead of at qualification.
    #[arg(long, conflicts_with = "stop_on_qualification")]
    pub stop_on_discrimination: bool,
    /// Stop once the policy qualifies: converged, discriminates and passes the driving test (the default
    /// of `train` and `launch`; a standalone `learner` trains on unless given this).
    #[arg(long)]
    pub stop_on_qualification: bool,
    /// Keep training until the time limit.
    #[arg(long, conflicts_with_all = ["stop_on_convergence", "stop_on_discrimination", "stop_on_qualification"])]
    pub no_stop: bool,
    /// No progress bar (log lines instead).
    #[arg(long)]
    pub quiet: bool,
    /// Memory the run may plan for, MiB (default 4096): a run whose replay, policies and agents need
    /// more refuses to start.
    #[arg(long)]
    pub memory_budget_mib: Option<u64>,
    /// Threads of the learner's step (`learner.threads`): 2 runs its critic and actor halves side by
    /// side, 1 one after the other. Default: 2 on a machine with two cores or more.
    #[arg(long, env = "GENEPI_LEARNER_THREADS")]
    pub learner_threads: Option<usize>,
}

impl TrainArgs {
    /// The config file with these flags applied.
    pub fn resolve(&self) -> Result<Config> {
        let mut cfg = Config::load_or_default(self.config.as_deref(), self.profile)?;
        let r = &mut cfg.run;
        if let Some(a) = self.agents {
            r.agents = a;
        }
        if let Some(s) = self.sharing {
            r.sharing = s;
        }
        if let Some(s) = self.seed {
            r.seed = s;
        }
        if let Some(m) = self.max_minutes {
            r.max_minutes = m;
        }
        if let Some(m) = self.memory_budget_mib {
            r.memory_budget_mib = m;
        }
        if self.stop_on_convergence {
            (r.stop_on_convergence, r.stop_on_discrimination, r.stop_on_qualification) = (true, false, false);
        }
        if self.stop_on_discrimination {
            (r.stop_on_discrimination, r.stop_on_qualification) = (true, false);
        }
        if self.stop_on_qualification {
            r.stop_on_qualification = true;
        }
        if self.no_stop {
            r.stop_on_convergence = false;
            r.stop_on_discrimination = false;
            r.stop_on_qualification = false;
        }
        if let Some(e) = self.eval_every_s {
            cfg.eval.every_s = e;
        }
        if let Some(t) = self.learner_threads {
            cfg.learner.threads = Some(t);
        }
        cfg.validate_training()?;
        Ok(cfg)
    }
}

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

/// The config of the run in `run` to resume, with `args` applied: refused when `run` holds no run or no
/// learner checkpoint to continue from.
pub fn resumed_config(run: &std::path::Path, args: &TrainArgs) -> Result<Config> {
    let config = run.join("config.toml");
    if !config.is_file() {
        anyhow::bail!("--resume {}: holds no run (no config.toml)", run.display());
    }
    let ckpt = genepi_learner::checkpoint::path_in(&genepi_run::plan::learner_checkpoint_dir(run));
    if !ckpt.is_file() {
        anyhow::bail!(
            "--resume {}: holds no learner checkpoint ({}): the run stopped before its first checkpoint, or was made by a genepi that did not checkpoint `train` runs",
            run.display(),
            ckpt.display()
        );
    }
    TrainArgs { config: Some(config), ..args.clone() }.resolve()
}

/// Files that say a folder holds a run.
const RUN_FILES: [&str; 3] = ["summary.json", "metrics.csv", "config.toml"];

/// Refuses an `--out` folder that already holds a run unless `overwrite` (a run is never replaced
/// silently).
pub fn check_out_dir(out: &std::path::Path, overwrite: bool) -> Result<()> {
    if out.exists() && !out.is_dir() {
        anyhow::bail!("--out {}: is a file, not a folder", out.display());
    }
    if let Some(f) = RUN_FILES.iter().find(|f| out.join(f).exists())
        && !overwrite
    {
        anyhow::bail!(
            "--out {}: holds a run already ({f}); choose another folder, or pass --overwrite to replace it",
            out.display()
        );
    }
    Ok(())
}

/// Runs `genepi train`.
pub fn run(cmd: &TrainCommand) -> Result<()> {
    let args = &cmd.train;
    let (cfg, out) = match &cmd.resume {
        Some(run) => (resumed_config(run, args)?, run.clone()),
        None => {
            let cfg = args.resolve()?;
            let out = args.out.clone().unwrap_or_else(|| {
                fresh_run_dir(std::path::Path::new("runs"), cfg.run.agents, cfg.run.sharing, cfg.run.seed)
            });
            check_out_dir(&out, cmd.overwrite)?;
            (cfg, out)
        }
    };
    if !(cmd.checkpoint_every_s.is_finite() && cmd.checkpoint_every_s > 0.0) {
        anyhow::bail!("--checkpoint-every-s {}: must be a positive number of seconds", cmd.checkpoint_every_s);
    }
    let resume = cmd.resume.is_some();
    tracing::info!(agents = cfg.run.agents, sharing = %cfg.run.sharing, seed = cfg.run.seed, out = %out.display(), resume, "training");
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new_spinner() };
    bar.set_style(ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}").expect("a valid template"));
    bar.enable_steady_tick(Duration::from_millis(200));
    let mut watch = crate::progress::Watch::new(crate::progress::Goals::of(&cfg));
    let mut last = 0.0;
    let mut last_log = 0.0;
    let quiet = args.quiet || bar.is_hidden();
    let opts = genepi_run::TrainOptions {
        metrics: cmd.metrics.metrics_listen,
        checkpoint_every_s: Some(cmd.checkpoint_every_s),
        resume,
    };
    let summary = genepi_run::train_with(&cfg, &out, &opts, |p| {
        if p.elapsed_s - last >= 1.0 || last == 0.0 {
            last = p.elapsed_s;
            let msg = watch.line(p);
            if quiet && p.elapsed_s - last_log >= 10.0 {
                tracing::info!("{}", crate::progress::one_line(&msg));
                last_log = p.elapsed_s;
            }
            bar.set_message(msg);
        }
    })?;
    bar.finish_and_clear();
    print_summary(&out, &summary);
    Ok(())
}

/// Prints what a finished run reached (for `train` and `launch`).
pub fn print_summary(out: &std::path::Path, summary: &genepi_learner::run::Summary) {
    let opt = |x: Option<f64>| x.map_or("not reached".into(), |v| format!("{v:.1} s"));
    let steps = |x: Option<u64>| x.map_or(String::new(), |v| format!(" ({v} learner steps)"));
    println!("run folder: {}", out.display());
    println!("stopped by: {}", summary.stopped_by.map_or("(still running)", |r| r.name()));
    println!("convergence: {}{}", opt(summary.time_to_convergence_s), steps(summary.steps_to_convergence));
    println!("discrimination: {}{}", opt(summary.time_to_discrimination_s), steps(summary.steps_to_discrimination));
    println!("qualification: {}{}", opt(summary.time_to_qualification_s), steps(summary.steps_to_qualification));
    if let (Some(b), Some(v)) = (summary.last_probe_braked_share, summary.last_probe_violation_share) {
        println!(
            "last driving test: {:.2} % of dangerous probes braked, {:.2} % monotonicity violations{}",
            100.0 * b,
            100.0 * v,
            summary.last_drive_collisions.map_or(String::new(), |c| format!(", {c} closed-loop collisions"))
        );
    }
    println!(
        "learner steps {}, agent decisions {}, {:.1} s; last round: mean {:.3}, worst {:.3}",
        summary.learner_steps,
        summary.decisions,
        summary.wall_time_s,
        summary.last_mean_score.unwrap_or(f32::NAN),
        summary.last_worst_score.unwrap_or(f32::NAN)
    );
    if let Some(share) = summary.envelope_share {
        println!("the safety envelope lowered {:.2} % of the training actions", 100.0 * share);
    }
    let reached = summary.furthest();
    let policy = out.join("policy.safetensors");
    match reached {
        Some(m) => println!("\npolicy.safetensors holds the {m} policy: {}", policy.display()),
        None => println!("\nno milestone reached: policy.safetensors holds the final weights: {}", policy.display()),
    }
    if reached != Some(genepi_proto::Milestone::Qualified) {
        println!("(not qualified: it has not passed the driving test; see docs/DRIVING.md)");
    }
    println!("serve it to any gRPC client:  genepi serve --checkpoint {}", policy.display());
    println!("take its driving test:        genepi drive-test --checkpoint {}", policy.display());
}

#[cfg(test)]
mod tests {
    use super::check_out_dir;

    #[test]
    fn a_folder_holding_a_run_is_not_replaced_silently() {
        let dir = tempfile::tempdir().unwrap();
        check_out_dir(&dir.path().join("new"), false).unwrap();
        check_out_dir(dir.path(), false).unwrap();
        std::fs::write(dir.path().join("metrics.csv"), "t\n").unwrap();
        let e = check_out_dir(dir.path(), false).unwrap_err().to_string();
        assert!(e.contains("holds a run already (metrics.csv)") && e.contains("--overwrite"), "{e}");
        check_out_dir(dir.path(), true).unwrap();
        let file = dir.path().join("metrics.csv");
        assert!(check_out_dir(&file, true).unwrap_err().to_string().contains("is a file"));
    }
}
