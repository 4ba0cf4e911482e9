//! `genepi sim`: one episode of a scenario driven by IDM drivers, with its metrics as a table, the
//! trajectories as CSV and a time–space diagram.

use anyhow::Result;
use genepi_actor::IdmDriver;
use genepi_qualify::readings::{episode_csv, run_episode};
use genepi_report::episodes::time_space;
use genepi_report::table::{agent_table, segment_table};
use genepi_run::config::Config;
use genepi_sim::Scenario;
use std::path::PathBuf;

/// Flags of `genepi sim`.
#[derive(clap::Args, Debug, Clone)]
pub struct SimArgs {
    /// Scenario: default (with training events), paper (without), heterogeneity, genericity or idm (here
    /// every one is driven by IDM drivers).
    #[arg(long, default_value = "idm")]
    pub scenario: Scenario,
    /// Vehicles on the segment (default: the config's traffic.vehicles; heterogeneity always has 5).
    #[arg(long)]
    pub vehicles: Option<usize>,
    /// Seed of every draw.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// TOML config ([road], [episode], [traffic], [motivation], [observation], [idm]).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The defaults the config starts from: `default` (the qualified driver) or `paper` (Table 2's setup).
    #[arg(long, value_parser = clap::builder::ValueParser::new(str::parse::<genepi_run::config::Profile>))]
    pub profile: Option<genepi_run::config::Profile>,

    /// Write the trajectories here (t, vehicle, x, v, a, ER, δ, v*).
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Draw a time–space diagram here (PNG).
    #[arg(long)]
    pub plot: Option<PathBuf>,
}

/// Runs `genepi sim`.
pub fn run(args: &SimArgs) -> Result<()> {
    let cfg = Config::load_or_default(args.config.as_deref(), args.profile)?;
    let base = cfg.segment();
    let seg_cfg = args.scenario.config(&base, args.vehicles.unwrap_or(base.traffic.vehicles));
    // The one rollout, with IDM drivers.
    let mut idm = IdmDriver { idm: cfg.idm.clone(), max_acceleration: seg_cfg.road.max_acceleration };
    let ep = run_episode(&seg_cfg, args.seed, &mut idm)?;
    if let Some(p) = &args.csv {
        genepi_report::out::stream(p, |w| episode_csv(&ep, w))?;
    }
    let n = ep.metrics.agents.len();
    println!("scenario {} (IDM drivers), {n} vehicles, seed {}\n", args.scenario, args.seed);
    print!("{}", agent_table(&ep.metrics).render());
    println!();
    print!("{}", segment_table(&ep.metrics).render());
    if let Some(p) = &args.csv {
        println!("\ntrajectories written to {}", p.display());
    }
    if let Some(p) = &args.plot {
        let title = format!("{} scenario, IDM drivers, {n} vehicles, seed {}", args.scenario, args.seed);
        time_space(p, &title, &ep, seg_cfg.road.length_m)?;
        println!("time–space diagram written to {}", p.display());
    }
    Ok(())
}
