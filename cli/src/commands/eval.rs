//! `genepi eval`: noise-free episodes of a scenario with a saved policy: per-agent time series,
//! metrics, the paper's Figures 7 and 8 (evaluated risk over time, each agent's δ dashed), speed over
//! time and the time–space diagram; the heterogeneity and genericity readings; and, for `idm`, the
//! learned policy next to IDM drivers on the same roads.

use crate::eval::EvalScenario;
use anyhow::{Result, bail};
use genepi_actor::{Driver, IdmDriver, PolicyDriver};
use genepi_learner::checkpoint::load_policy;
use genepi_policy::PolicySet;
use genepi_qualify::readings::{
    Episode, Reference, evaluate, ordered_as_delta, policy_road, queue_readings, reference, risk_readings,
};
use genepi_report::episodes::{
    comparison_figures, episode_figures, lane_figures, lane_table, lane_title, queue_table, reference_table, risk_table,
};
use genepi_report::out::OutDir;
use genepi_report::table::{agent_table, segment_table};
use genepi_run::config::Config;
use genepi_sim::{RingConfig, Scenario, SegmentConfig};
use genepi_traffic::{LaneExperiment, StringConfig, WaveConfig, lanes};
use std::path::PathBuf;

/// Flags of `genepi eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// A `policy.safetensors` written by `genepi train`, or a learner checkpoint (`learner.safetensors`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// default (with training events), paper (without), heterogeneity, genericity, idm (the policy and
    /// IDM drivers side by side), queue, ring (a closed ring) or platoon (a disturbed head and its
    /// followers); ring and platoon drive the policy and IDM side by side.
    #[arg(long, default_value = "default")]
    pub scenario: EvalScenario,
    /// Agents (default 10; heterogeneity and genericity always have 5; queue 20; ring 22 vehicles;
    /// platoon 10 followers).
    #[arg(long)]
    pub agents: Option<usize>,
    /// ring: its circumference, m (Sugiyama et al.'s 230 m by default).
    #[arg(long, default_value_t = 230.0)]
    pub ring_length: f32,
    /// ring: seconds driven (the last half is read).
    #[arg(long, default_value_t = 600.0)]
    pub seconds: f32,
    /// ring: standard deviation of an acceleration noise added to every decision, m/s².
    #[arg(long, default_value_t = 0.0)]
    pub noise: f32,
    /// platoon: the head's base speed, m/s.
    #[arg(long, default_value_t = 20.0)]
    pub base_speed: f32,
    /// platoon: amplitude of the head's sinusoidal speed disturbance (one period, braking first), m/s.
    #[arg(long, default_value_t = 3.0)]
    pub amplitude: f32,
    /// platoon: its frequency, Hz.
    #[arg(long, default_value_t = 0.05)]
    pub frequency: f32,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Episodes, seeds seed, seed + 1, ...
    #[arg(long, default_value_t = 1)]
    pub episodes: u64,
    /// Output folder (CSV, JSON, PNG).
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the figures.
    #[arg(long)]
    pub plot: bool,
    /// TOML config (the road; default: the training defaults; the observation layout follows the policy).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The safety envelope.
    #[command(flatten)]
    pub envelope: crate::flags::EnvelopeArg,
    /// Heterogeneity road with these accepted risks instead (5 values, front vehicle first), e.g. unseen
    /// ordered lists such as `1.5,2.8,2.6,2.4,2.2`.
    #[arg(long, value_delimiter = ',')]
    pub risk_thresholds: Option<Vec<f64>>,
    /// Decisions with a leader over which "mean ER once caught up" is taken.
    #[arg(long, default_value_t = 60)]
    pub window: usize,
}

/// Runs `genepi eval`.
pub fn run(args: &EvalArgs) -> Result<()> {
    let mut set = load_policy(&args.checkpoint, None)?;
    args.envelope.apply(&mut set);
    let base = Config::load_or_default(args.config.as_deref(), None)?;
    let road = policy_road(base.segment(), &set);
    let scenario = match args.scenario {
        EvalScenario::Road(s) => s,
        EvalScenario::Ring | EvalScenario::Platoon => return run_lane(args, &set, &road, &base.idm),
    };
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let seeds: Vec<u64> = (args.seed..args.seed.saturating_add(args.episodes)).collect();
    let thresholds = args.risk_thresholds.as_deref();
    let ev = evaluate(&set, &road, &base.idm, scenario, args.agents, thresholds, &seeds)?;
    let out = OutDir::create(&args.out, "--out")?;
    let (cfg, policy_eps, idm_eps) = (&ev.cfg, &ev.policy, &ev.idm);
    println!(
        "scenario {} with policy version {} ({}), {} vehicles, seeds {}..={}\n",
        scenario,
        set.version,
        set.sharing(),
        cfg.traffic.vehicles,
        seeds[0],
        seeds[seeds.len() - 1]
    );
    if set.envelope().is_some() {
        println!(
            "the safety envelope lowered {:.2} % of the policy's {} actions\n",
            100.0 * ev.envelope_share,
            ev.decisions
        );
    }
    let first = &policy_eps[0];
    print!("{}", agent_table(&first.metrics).render());
    println!();
    print!("{}", segment_table(&first.metrics).render());

    if matches!(scenario, Scenario::Heterogeneity | Scenario::Genericity) {
        let readings = risk_readings(first, args.window);
        let followers: Vec<_> = readings.iter().filter(|r| r.mean_risk.is_some()).cloned().collect();
        let t = risk_table(&followers);
        println!("\nmean evaluated risk over each follower's last {} decisions with a leader:", args.window);
        print!("{}", t.render());
        println!("ordered as their δ: {}", if ordered_as_delta(&followers) { "yes" } else { "no" });
        out.json("risk_readings.json", &readings)?;
    }
    if scenario == Scenario::Queue {
        let len = cfg.road.vehicle_length_m;
        let runs: Vec<(&str, &Episode, _)> = [("learned policy", &policy_eps), ("IDM", &idm_eps)]
            .into_iter()
            .flat_map(|(name, eps)| eps.iter().map(move |e| (name, e, queue_readings(e, len))))
            .collect();
        let t = queue_table(&runs);
        let all: Vec<_> =
            runs.iter().map(|(d, e, q)| serde_json::json!({"driver": d, "seed": e.seed, "queue": q})).collect();
        println!(
            "
the standing queue and its discharge (start: 1 m/s after standing below 0.1 m/s):"
        );
        print!("{}", t.render());
        out.json("queue_readings.json", &all)?;
    }
    if scenario == Scenario::Idm {
        let rows: Vec<Reference> = vec![reference("learned policy", policy_eps), reference("IDM", idm_eps)];
        let t = reference_table(&rows);
        println!("\nhuman-driver reference over {} episode(s):", seeds.len());
        print!("{}", t.render());
        out.json("reference.json", &rows)?;
        out.write("reference.md", t.markdown())?;
    }
    let mut runs: Vec<(&str, &Episode)> = policy_eps.iter().map(|e| ("policy", e)).collect();
    runs.extend(idm_eps.iter().map(|e| ("idm", e)));
    out.stream("trajectories.csv", |w| genepi_qualify::readings::samples_csv(&runs, w))?;
    let metrics: Vec<_> =
        runs.iter().map(|(d, e)| serde_json::json!({"driver": d, "seed": e.seed, "metrics": e.metrics})).collect();
    out.json("metrics.json", &metrics)?;
    if args.plot {
        episode_figures(out.path(), "policy", first, cfg)?;
        if let Some(e) = idm_eps.first() {
            episode_figures(out.path(), "idm", e, cfg)?;
            comparison_figures(out.path(), first, e)?;
        }
    }
    println!("\nwritten to {}", args.out.display());
    Ok(())
}

/// `genepi eval --scenario ring|platoon`: the policy and IDM on the same lane and seed.
fn run_lane(args: &EvalArgs, set: &PolicySet, road: &SegmentConfig, idm: &genepi_sim::Idm) -> Result<()> {
    let experiment = if args.scenario == EvalScenario::Ring {
        let ring = RingConfig {
            length_m: args.ring_length,
            vehicles: args.agents.unwrap_or(22),
            noise_m_s2: args.noise,
            ..WaveConfig::sugiyama().ring
        };
        LaneExperiment::Ring(WaveConfig { ring, duration_s: args.seconds, measure_s: 0.5 * args.seconds })
    } else {
        let string = StringConfig {
            followers: args.agents.unwrap_or(10),
            base_speed: args.base_speed,
            ..StringConfig::default()
        };
        LaneExperiment::Platoon { platoon: string.platoon(args.amplitude, args.frequency), settle_s: string.settle_s }
    };
    let out = OutDir::create(&args.out, "--out")?;
    let mut policy = PolicyDriver::new(set);
    let mut idm = IdmDriver { idm: idm.clone(), max_acceleration: road.road.max_acceleration };
    let drivers: Vec<(&str, &mut dyn Driver)> = vec![("policy", &mut policy), ("idm", &mut idm)];
    let runs = lanes::record(drivers, &road.road, &road.motivation, &experiment, args.seed)?;
    let t = lane_table(&runs);
    println!("{}\n", lane_title(&experiment, set.version, args.seed));
    print!("{}", t.render());
    out.json("lane.json", &runs)?;
    out.write("lane.md", t.markdown())?;
    out.stream("trajectories.csv", |w| lanes::lane_csv(&runs, w))?;
    if args.plot {
        let ring_length = matches!(experiment, LaneExperiment::Ring(_)).then_some(args.ring_length);
        for run in &runs {
            lane_figures(out.path(), run, ring_length)?;
        }
    }
    println!("\nwritten to {}", args.out.display());
    Ok(())
}
