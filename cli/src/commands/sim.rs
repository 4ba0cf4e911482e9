//! `genepi sim`: one episode of a scenario driven by IDM drivers, with its metrics as a table, the
//! trajectories as CSV and a time–space diagram.

use crate::plot::{self, Trajectory};
use crate::table::{Table, opt};
use anyhow::{Context, Result};
use genepi_run::config::Config;
use genepi_sim::{EpisodeMetrics, Scenario, Segment};
use std::io::Write;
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
    let mut seg = Segment::new(seg_cfg, args.seed)?;
    let n = seg.agents();
    let max_a = seg.config().road.max_acceleration;
    let mut csv = match &args.csv {
        Some(p) => {
            let f = std::fs::File::create(p).with_context(|| format!("creating {}", p.display()))?;
            let mut w = std::io::BufWriter::new(f);
            writeln!(
                w,
                "time_s,vehicle,x_m,speed_mps,acceleration_mps2,evaluated_risk,risk_threshold,desired_speed_mps,scripted"
            )?;
            Some(w)
        }
        None => None,
    };
    let mut trajectories: Vec<Trajectory> = vec![Vec::new(); n];
    let mut actions = vec![0.0f32; n];
    let metrics = loop {
        let t = seg.time_s();
        for v in seg.vehicles() {
            if v.agent as usize >= trajectories.len() {
                trajectories.resize(v.agent as usize + 1, Vec::new());
            }
            trajectories[v.agent as usize].push((t, v.x, v.speed));
            if let Some(w) = csv.as_mut() {
                let er = v.evaluated_risk.map_or(String::new(), |e| format!("{e:.4}"));
                writeln!(
                    w,
                    "{t:.1},{},{:.3},{:.3},{:.3},{er},{:.3},{:.3},{}",
                    v.agent,
                    v.x,
                    v.speed,
                    v.acceleration,
                    v.risk_threshold,
                    v.desired_speed,
                    v.scripted.map_or("", |k| k.name())
                )?;
            }
        }
        for &i in seg.active() {
            actions[i as usize] = cfg.idm.action(seg.driver_state(i as usize), max_a);
        }
        if seg.step(&actions)?.episode_ended {
            break seg.last_episode().cloned().context("a finished episode has metrics")?;
        }
    };
    if let Some(mut w) = csv {
        w.flush()?;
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
        plot::time_space(p, &title, &trajectories, seg.config().road.length_m)?;
        println!("time–space diagram written to {}", p.display());
    }
    Ok(())
}

/// Per-agent metrics of an episode.
pub fn agent_table(m: &EpisodeMetrics) -> Table {
    let mut t = Table::new([
        "agent",
        "v* m/s",
        "δ",
        "score",
        "trip s",
        "collisions",
        "|v-v*| m/s",
        "ER>δ",
        "min TTC s",
        "mean THW s",
    ]);
    for a in &m.agents {
        t.row([
            a.agent.to_string(),
            format!("{:.2}", a.desired_speed),
            format!("{:.2}", a.risk_threshold),
            format!("{:.3}", a.score),
            format!("{:.1}", a.trip_time_s),
            a.collisions.to_string(),
            format!("{:.2}", a.mean_abs_speed_error),
            format!("{:.1}%", 100.0 * a.share_over_risk),
            opt(a.min_ttc_s, 1),
            opt(a.mean_thw_s, 2),
        ]);
    }
    t
}

/// Per-segment metrics of an episode, with the mean and worst agent scores.
pub fn segment_table(m: &EpisodeMetrics) -> Table {
    let s = &m.segment;
    let mut t = Table::new(["segment", "value"]);
    t.row(["mean speed (m/s)".to_owned(), format!("{:.2}", s.mean_speed)]);
    t.row(["throughput (veh/h)".to_owned(), format!("{:.0}", s.throughput_per_hour)]);
    t.row(["collisions".to_owned(), s.collisions.to_string()]);
    t.row(["duration (s)".to_owned(), format!("{:.1}", s.duration_s)]);
    t.row(["agent decisions".to_owned(), s.agent_decisions.to_string()]);
    t.row(["clamped actions".to_owned(), s.clamped_actions.to_string()]);
    t.row(["mean agent score".to_owned(), format!("{:.3}", m.mean_score())]);
    t.row(["worst agent score".to_owned(), format!("{:.3}", m.worst_score())]);
    t
}
