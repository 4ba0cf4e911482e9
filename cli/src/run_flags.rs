//! The training flags that `train`, `launch` and the `learner` role share ([`TrainArgs`]).

use anyhow::Result;
use genepi_policy::Sharing;
use genepi_run::config::Config;
use std::path::{Path, PathBuf};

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

/// The run's config and folder: the run in `resume` with its config.toml ([`genepi_run::folder::resumable`]),
/// else the config `args` name and their `--out` ([`genepi_run::folder::fresh_run_folder`]); `args`
/// applied either way.
pub fn config_and_folder(args: &TrainArgs, resume: Option<&Path>, overwrite: bool) -> Result<(Config, PathBuf)> {
    if let Some(run) = resume {
        let config = genepi_run::folder::resumable(run)?;
        return Ok((TrainArgs { config: Some(config), ..args.clone() }.resolve()?, run.to_owned()));
    }
    let cfg = args.resolve()?;
    let out = genepi_run::folder::fresh_run_folder(args.out.as_deref(), &cfg, overwrite)?;
    Ok((cfg, out))
}
