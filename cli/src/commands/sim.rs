//! `genepi sim`: one episode of a scenario driven by IDM drivers, with its metrics as a table, the
//! trajectories as CSV and a time–space diagram.

use anyhow::{Context, Result};
use genepi_actor::{IdmDriver, rollout};
use genepi_report::figure::{self, Trajectory};
use genepi_report::table::{agent_table, segment_table};
use genepi_run::config::Config;
use genepi_sim::{Scenario, Segment};
use std::fmt::Write;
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
    let vehicles = args.vehicles.unwrap_or(base.traffic.vehicles);
    let seg_cfg = args.scenario.config(&base, vehicles);
    let mut segments = [Segment::new(seg_cfg, args.seed)?];
    let n = segments[0].agents();
    let (max_a, length_m) = (segments[0].config().road.max_acceleration, segments[0].config().road.length_m);
    let mut trajectories: Vec<Trajectory> = vec![Vec::new(); n];
    let mut rows = String::new();
    let mut record = |seg: &Segment| {
        let t = seg.time_s();
        for v in seg.vehicles() {
            if v.agent as usize >= trajectories.len() {
                trajectories.resize(v.agent as usize + 1, Vec::new());
            }
            trajectories[v.agent as usize].push((t, v.x, v.speed));
            if args.csv.is_some() {
                let er = v.evaluated_risk.map_or(String::new(), |e| format!("{e:.4}"));
                let kind = v.scripted.map_or("", |k| k.name());
                // Writing into a String cannot fail.
                let _ = writeln!(
                    rows,
                    "{t:.1},{},{:.3},{:.3},{:.3},{er},{:.3},{:.3},{kind}",
                    v.agent, v.x, v.speed, v.acceleration, v.risk_threshold, v.desired_speed
                );
            }
        }
    };
    // The one rollout, with IDM drivers.
    record(&segments[0]);
    let mut idm = IdmDriver { idm: cfg.idm.clone(), max_acceleration: max_a };
    let metrics = rollout(&mut segments, &[0], &mut idm, |_, seg| record(seg))?.remove(0);
    if let Some(p) = &args.csv {
        let header =
            "time_s,vehicle,x_m,speed_mps,acceleration_mps2,evaluated_risk,risk_threshold,desired_speed_mps,scripted\n";
        std::fs::write(p, header.to_owned() + &rows).with_context(|| format!("writing {}", p.display()))?;
    }
    println!("scenario {} (IDM drivers), {n} vehicles, seed {}\n", args.scenario, args.seed);
    print!("{}", agent_table(&metrics).render());
    println!();
    print!("{}", segment_table(&metrics).render());
    if let Some(p) = &args.csv {
        println!("\ntrajectories written to {}", p.display());
    }
    if let Some(p) = &args.plot {
        let title = format!("{} scenario, IDM drivers, {n} vehicles, seed {}", args.scenario, args.seed);
        figure::time_space(p, &title, &trajectories, length_m)?;
        println!("time–space diagram written to {}", p.display());
    }
    Ok(())
}
