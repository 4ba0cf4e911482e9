//! `genepi drive-test`: the driving test (docs/ROAD.md, "Qualified") of a saved policy or of IDM: state
//! probes and closed-loop cases with a verdict each, a table, JSON, and time–space figures of the cases.

use anyhow::{Result, bail};
use genepi_actor::{Driver, IdmDriver, PolicyDriver};
use genepi_learner::checkpoint::load_policy;
use genepi_qualify::drive_test::drive_test;
use genepi_qualify::readings::policy_road;
use genepi_report::drive_test::{case_figures, render};
use genepi_report::out::OutDir;
use genepi_run::config::{Config, Profile};
use std::path::PathBuf;

/// Flags of `genepi drive-test`.
#[derive(clap::Args, Debug, Clone)]
pub struct DriveTestArgs {
    /// A `policy.safetensors` written by `genepi train` (or use `--idm`).
    #[arg(long, required_unless_present = "idm", conflicts_with = "idm")]
    pub checkpoint: Option<PathBuf>,
    /// Test IDM drivers (the config's `[idm]`, default parameters otherwise), the reference.
    #[arg(long)]
    pub idm: bool,
    /// TOML run config: the road and motivations of the closed-loop cases, and `[drive_test]`.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Only the state probes (no closed-loop cases).
    #[arg(long)]
    pub probes_only: bool,
    /// Write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Draw a time–space figure of each closed-loop case (first seed) into this folder.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// The safety envelope.
    #[command(flatten)]
    pub envelope: crate::flags::EnvelopeArg,
    /// The defaults the config starts from (`default` or `paper`); the road follows the policy file.
    #[arg(long, value_parser = clap::builder::ValueParser::new(str::parse::<Profile>))]
    pub profile: Option<Profile>,
}

/// Runs `genepi drive-test`; fails (exit status 1) when the driver does not pass.
pub fn run(args: &DriveTestArgs) -> Result<()> {
    let cfg = Config::load_or_default(args.config.as_deref(), args.profile)?;
    let mut road = cfg.segment();
    let mut set;
    let mut driver: Box<dyn Driver> = match &args.checkpoint {
        Some(path) => {
            set = load_policy(path, None)?;
            args.envelope.apply(&mut set);
            road = policy_road(road, &set);
            Box::new(PolicyDriver::new(&set))
        }
        None => Box::new(IdmDriver { idm: cfg.idm.clone(), max_acceleration: road.road.max_acceleration }),
    };
    road.validate()?;
    let mut traces = Vec::new();
    let want_traces = args.plot.is_some() && !args.probes_only;
    let report =
        drive_test(&cfg.drive_test, &road, driver.as_mut(), !args.probes_only, want_traces.then_some(&mut traces))?;
    print!("{}", render(&report, &cfg.drive_test));
    if let Some(p) = &args.json {
        genepi_report::out::json(p, &report)?;
        println!("report written to {}", p.display());
    }
    if let Some(dir) = &args.plot {
        let dir = OutDir::create(dir, "--plot")?;
        case_figures(dir.path(), &report.driver, cfg.drive_test.case_seeds[0], &traces)?;
        println!("figures written to {}", dir.path().display());
    }
    if !report.passed {
        bail!("{} did not pass the driving test", report.driver);
    }
    Ok(())
}
