//! `genepi eval`: noise-free episodes of a scenario with a saved policy: per-agent time series,
//! metrics, the paper's Figures 7 and 8 (evaluated risk over time, each agent's δ dashed), speed over
//! time and the time–space diagram; the heterogeneity and genericity readings; and, for `idm`, the
//! learned policy next to IDM drivers on the same roads.

use crate::eval::{EvalScenario, RING_COLUMNS, ring_cells};
use crate::plot::{self, Curve, Trajectory};
use crate::table::{Table, agent_table, opt, segment_table};
use anyhow::{Context, Result, bail};
use genepi_actor::{IdmDriver, PolicyDriver};
use genepi_learner::checkpoint::load_policy;
use genepi_qualify::readings::{
    Episode, Reference, ordered_as_delta, policy_road, queue_readings, reference, risk_readings, run_episode,
};
use genepi_run::config::Config;
use genepi_sim::{Scenario, SegmentConfig};
use std::io::Write;
use std::path::{Path, PathBuf};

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

/// Writes `write` into the file at `path`, buffered.
fn write_file(path: &Path, write: impl FnOnce(&mut dyn Write) -> std::io::Result<()>) -> Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut w = std::io::BufWriter::new(f);
    write(&mut w).and_then(|()| w.flush()).with_context(|| format!("writing {}", path.display()))
}

/// Per-agent series of an episode: evaluated risk, speed, and the trajectory.
struct Series {
    risk: Vec<Vec<(f32, f32)>>,
    speed: Vec<Vec<(f32, f32)>>,
    tracks: Vec<Trajectory>,
}

impl Series {
    fn of(ep: &Episode) -> Self {
        let n = ep.metrics.agents.len();
        let mut s = Series { risk: vec![Vec::new(); n], speed: vec![Vec::new(); n], tracks: vec![Vec::new(); n] };
        for x in ep.samples.iter().filter(|x| (x.agent as usize) < n) {
            let k = x.agent as usize;
            s.risk[k].push((x.t, x.er.unwrap_or(f32::NAN)));
            s.speed[k].push((x.t, x.v));
            s.tracks[k].push((x.t, x.x, x.v));
        }
        s
    }
}

/// Agents drawn in the time series (the legend stays readable).
const SHOWN: usize = 12;

fn agent_label(ep: &Episode, k: usize) -> String {
    let a = &ep.metrics.agents[k];
    format!("agent {k}: δ {:.2}, v* {:.1}", a.risk_threshold, a.desired_speed)
}

/// The figures of one driver's episode; agent k has the same colour in each (and in the comparison).
fn plots(out: &Path, name: &str, ep: &Episode, cfg: &SegmentConfig) -> Result<()> {
    let s = Series::of(ep);
    let agents = &ep.metrics.agents;
    let show = agents.len().min(SHOWN);
    let risk_curves: Vec<Curve> = (0..show)
        .filter(|&k| s.risk[k].iter().any(|p| p.1.is_finite()))
        .map(|k| Curve::of_agent(k, agent_label(ep, k), s.risk[k].clone(), Some(agents[k].risk_threshold)))
        .collect();
    plot::time_series(
        &out.join(format!("{name}-risk.png")),
        &format!("{name}: evaluated risk (dashed: each agent's δ)"),
        "evaluated risk",
        &risk_curves,
    )?;
    let speed_curves: Vec<Curve> = (0..show)
        .map(|k| Curve::of_agent(k, agent_label(ep, k), s.speed[k].clone(), Some(agents[k].desired_speed)))
        .collect();
    plot::time_series(
        &out.join(format!("{name}-speed.png")),
        &format!("{name}: speed (dashed: each agent's v*)"),
        "speed (m/s)",
        &speed_curves,
    )?;
    plot::time_space(
        &out.join(format!("{name}-time-space.png")),
        &format!("{name}: time–space diagram"),
        &s.tracks,
        cfg.road.length_m,
    )?;
    Ok(())
}

/// The policy and IDM on the same road and seed, overlaid: each agent in its colour, the policy solid
/// and IDM dashed (`comparison-speed.png`, `comparison-risk.png`).
fn comparison_plots(out: &Path, policy: &Episode, idm: &Episode) -> Result<()> {
    let (p, i) = (Series::of(policy), Series::of(idm));
    let show = policy.metrics.agents.len().min(idm.metrics.agents.len()).min(SHOWN);
    for (what, unit, pick) in [
        ("speed", "speed (m/s)", (|s: &Series, k: usize| s.speed[k].clone()) as fn(&Series, usize) -> Vec<(f32, f32)>),
        ("risk", "evaluated risk", |s: &Series, k: usize| s.risk[k].clone()),
    ] {
        let mut curves = Vec::new();
        for k in 0..show {
            for (driver, series, dashed) in [("policy", &p, false), ("IDM", &i, true)] {
                let points = pick(series, k);
                if points.iter().any(|x| x.1.is_finite()) {
                    let mut c = Curve::of_agent(k, format!("agent {k}, {driver}"), points, None);
                    c.dashed = dashed;
                    curves.push(c);
                }
            }
        }
        plot::time_series(
            &out.join(format!("comparison-{what}.png")),
            &format!("{what}: learned policy (solid) and IDM (dashed), seed {}", policy.seed),
            unit,
            &curves,
        )?;
    }
    Ok(())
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
    let agents =
        args.agents.unwrap_or(if scenario == Scenario::Queue { genepi_sim::scenario::QUEUE_AGENTS } else { 10 });
    let mut cfg = scenario.config(&road, agents);
    if let Some(d) = &args.risk_thresholds {
        if !matches!(scenario, Scenario::Heterogeneity | Scenario::Genericity) {
            bail!("--risk-thresholds: only for the heterogeneity and genericity scenarios");
        }
        cfg.motivation.risk_threshold = genepi_sim::Dist::PerAgent { values: d.clone() };
    }
    cfg.validate()?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating --out {}", args.out.display()))?;
    let seeds: Vec<u64> = (args.seed..args.seed + args.episodes).collect();
    let mut driver = PolicyDriver::new(&set);
    let policy_eps: Vec<Episode> =
        seeds.iter().map(|&s| run_episode(&cfg, s, &mut driver)).collect::<Result<_, _>>()?;
    let mut idm = IdmDriver { idm: base.idm.clone(), max_acceleration: cfg.road.max_acceleration };
    let idm_eps: Vec<Episode> = if matches!(scenario, Scenario::Idm | Scenario::Queue) {
        seeds.iter().map(|&s| run_episode(&cfg, s, &mut idm)).collect::<Result<_, _>>()?
    } else {
        Vec::new()
    };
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
            100.0 * driver.envelope_share(),
            driver.decisions
        );
    }
    let first = &policy_eps[0];
    print!("{}", agent_table(&first.metrics).render());
    println!();
    print!("{}", segment_table(&first.metrics).render());

    if matches!(scenario, Scenario::Heterogeneity | Scenario::Genericity) {
        let readings = risk_readings(first, args.window);
        let followers: Vec<_> = readings.iter().filter(|r| r.mean_risk.is_some()).cloned().collect();
        let mut t = Table::new([
            "follower",
            "δ",
            "v* m/s",
            "mean ER once caught up",
            "ER − δ",
            "peak ER − δ",
            "decisions with a leader",
        ]);
        for r in &followers {
            t.row([
                r.agent.to_string(),
                format!("{:.2}", r.delta),
                format!("{:.2}", r.desired),
                opt(r.mean_risk, 3),
                opt(r.mean_risk.map(|m| m - r.delta), 3),
                opt(r.peak_risk.map(|m| m - r.delta), 3),
                r.with_leader.to_string(),
            ]);
        }
        println!("\nmean evaluated risk over each follower's last {} decisions with a leader:", args.window);
        print!("{}", t.render());
        println!("ordered as their δ: {}", if ordered_as_delta(&followers) { "yes" } else { "no" });
        std::fs::write(args.out.join("risk_readings.json"), serde_json::to_string_pretty(&readings)? + "\n")?;
    }
    if scenario == Scenario::Queue {
        let len = cfg.road.vehicle_length_m;
        let mut t = Table::new([
            "driver",
            "seed",
            "queued",
            "standstill gap m, median [min–max]",
            "start delay s, median [max]",
            "trips done",
        ]);
        let mut all = Vec::new();
        for (name, eps) in [("learned policy", &policy_eps), ("IDM", &idm_eps)] {
            for e in eps.iter() {
                let q = queue_readings(e, len);
                let mut gaps: Vec<f32> = q.iter().map(|r| r.standstill_gap_m).filter(|g| g.is_finite()).collect();
                let mut delays: Vec<f32> = q.iter().filter_map(|r| r.start_delay_s).collect();
                gaps.sort_by(f32::total_cmp);
                delays.sort_by(f32::total_cmp);
                let median = |v: &[f32]| v.get(v.len() / 2).copied();
                let exited = e.metrics.agents.iter().filter(|a| a.exited).count();
                t.row([
                    name.to_owned(),
                    e.seed.to_string(),
                    q.len().to_string(),
                    format!(
                        "{} [{}–{}]",
                        opt(median(&gaps), 2),
                        opt(gaps.first().copied(), 2),
                        opt(gaps.last().copied(), 2)
                    ),
                    format!("{} [{}]", opt(median(&delays), 2), opt(delays.last().copied(), 2)),
                    format!("{exited}/{}", e.metrics.agents.len()),
                ]);
                all.push(serde_json::json!({"driver": name, "seed": e.seed, "queue": q}));
            }
        }
        println!(
            "
the standing queue and its discharge (start: 1 m/s after standing below 0.1 m/s):"
        );
        print!("{}", t.render());
        std::fs::write(args.out.join("queue_readings.json"), serde_json::to_string_pretty(&all)? + "\n")?;
    }
    if scenario == Scenario::Idm {
        let rows: Vec<Reference> = vec![reference("learned policy", &policy_eps), reference("IDM", &idm_eps)];
        let mut t = Table::new([
            "driver",
            "mean speed m/s",
            "throughput veh/h",
            "collisions",
            "min TTC s",
            "ER > δ",
            "mean |v − v*| m/s",
            "mean score",
        ]);
        for r in &rows {
            t.row([
                r.driver.clone(),
                format!("{:.2}", r.mean_speed),
                format!("{:.0}", r.throughput_per_hour),
                r.collisions.to_string(),
                opt(r.min_ttc_s, 2),
                format!("{:.1} %", 100.0 * r.share_over_risk),
                format!("{:.2}", r.mean_abs_speed_error),
                format!("{:.3}", r.mean_score),
            ]);
        }
        println!("\nhuman-driver reference over {} episode(s):", seeds.len());
        print!("{}", t.render());
        std::fs::write(args.out.join("reference.json"), serde_json::to_string_pretty(&rows)? + "\n")?;
        std::fs::write(args.out.join("reference.md"), t.markdown())?;
    }
    let mut runs: Vec<(&str, &Episode)> = policy_eps.iter().map(|e| ("policy", e)).collect();
    runs.extend(idm_eps.iter().map(|e| ("idm", e)));
    write_file(&args.out.join("trajectories.csv"), |w| genepi_qualify::readings::samples_csv(&runs, w))?;
    let metrics: Vec<_> =
        runs.iter().map(|(d, e)| serde_json::json!({"driver": d, "seed": e.seed, "metrics": e.metrics})).collect();
    std::fs::write(args.out.join("metrics.json"), serde_json::to_string_pretty(&metrics)? + "\n")?;
    if args.plot {
        plots(&args.out, "policy", first, &cfg)?;
        if let Some(e) = idm_eps.first() {
            plots(&args.out, "idm", e, &cfg)?;
            comparison_plots(&args.out, first, e)?;
        }
    }
    println!("\nwritten to {}", args.out.display());
    Ok(())
}

/// `genepi eval --scenario ring|platoon`: the policy and IDM on the same lane and seed.
fn run_lane(
    args: &EvalArgs,
    set: &genepi_policy::PolicySet,
    road: &SegmentConfig,
    idm: &genepi_sim::Idm,
) -> Result<()> {
    use genepi_traffic::files::{LaneSample, lane_csv};
    use genepi_traffic::{StringConfig, WaveConfig, measure_platoon, ring_wave_with};
    let ring = args.scenario == EvalScenario::Ring;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating --out {}", args.out.display()))?;
    let mut policy = PolicyDriver::new(set);
    let mut idm = IdmDriver { idm: idm.clone(), max_acceleration: road.road.max_acceleration };
    let drivers: [(&str, &mut dyn genepi_actor::Driver); 2] = [("policy", &mut policy), ("idm", &mut idm)];
    let mut readings = Vec::new();
    let mut rows: Vec<(&str, Vec<LaneSample>)> = Vec::new();
    let mut t = if ring {
        Table::new(std::iter::once("driver").chain(RING_COLUMNS))
    } else {
        Table::new([
            "driver",
            "ratios to the vehicle ahead, front first",
            "largest",
            "head→tail",
            "string stable",
            "min gap m",
            "collisions",
        ])
    };
    let wave = WaveConfig {
        ring: genepi_sim::RingConfig {
            length_m: args.ring_length,
            vehicles: args.agents.unwrap_or(22),
            noise_m_s2: args.noise,
            ..WaveConfig::sugiyama().ring
        },
        duration_s: args.seconds,
        measure_s: 0.5 * args.seconds,
    };
    let string =
        StringConfig { followers: args.agents.unwrap_or(10), base_speed: args.base_speed, ..StringConfig::default() };
    let platoon = string.platoon(args.amplitude, args.frequency);
    for (name, driver) in drivers {
        let mut recorded = Vec::new();
        let record = |lane: &genepi_sim::Lane| {
            let t = lane.time_s() as f32;
            recorded.extend(lane.vehicles().map(|v| LaneSample { t, v }));
        };
        if ring {
            let w = ring_wave_with(driver, &road.road, &road.motivation, &wave, args.seed, record)?;
            t.row(std::iter::once(name.to_owned()).chain(ring_cells(&w)));
            readings.push(serde_json::json!({"driver": name, "ring": w}));
        } else {
            let c =
                measure_platoon(driver, &road.road, &road.motivation, &platoon, string.settle_s, args.seed, record)?;
            let ratios: Vec<String> = c.ratios.iter().map(|r| format!("{r:.3}")).collect();
            t.row([
                name.to_owned(),
                ratios.join(" "),
                format!("{:.3}", c.max_ratio),
                format!("{:.3}", c.head_to_tail),
                if c.stable { "yes" } else { "no" }.to_owned(),
                format!("{:.2}", c.min_gap_m),
                c.collisions.to_string(),
            ]);
            readings.push(serde_json::json!({"driver": name, "platoon": c}));
        }
        rows.push((name, recorded));
    }
    if ring {
        println!(
            "ring: {} vehicles on {} m ({:.1} veh/km), {} s (the last half read), policy version {}, seed {}\n",
            wave.ring.vehicles,
            wave.ring.length_m,
            wave.ring.density_per_km(),
            args.seconds,
            set.version,
            args.seed
        );
    } else {
        let d = platoon.disturbance.expect("a disturbance");
        println!(
            "platoon: a head at {} m/s, {} m/s × sin at {} Hz from {} s (peak {:.2} m/s²), {} followers, policy version {}, seed {}\n",
            platoon.base_speed,
            d.amplitude,
            d.frequency_hz,
            d.start_s,
            d.peak_acceleration(),
            platoon.followers,
            set.version,
            args.seed
        );
    }
    print!("{}", t.render());
    std::fs::write(args.out.join("lane.json"), serde_json::to_string_pretty(&readings)? + "\n")?;
    std::fs::write(args.out.join("lane.md"), t.markdown())?;
    write_file(&args.out.join("trajectories.csv"), |w| lane_csv(&rows, w))?;
    if args.plot {
        for (name, recorded) in &rows {
            let n = recorded.iter().map(|r| r.v.index + 1).max().unwrap_or(0);
            let tracks = if ring {
                plot::ring_laps(recorded.iter().map(|r| (r.v.index, r.t, r.v.position as f32, r.v.speed)), n)
            } else {
                let mut tracks: Vec<Trajectory> = vec![Vec::new(); n];
                for r in recorded {
                    tracks[r.v.index].push((r.t, r.v.odometer as f32, r.v.speed));
                }
                tracks
            };
            let length = if ring { args.ring_length } else { tracks.iter().flatten().map(|p| p.1).fold(0.0, f32::max) };
            plot::time_space(
                &args.out.join(format!("{name}-time-space.png")),
                &format!("{name}: time–space diagram"),
                &tracks,
                length,
            )?;
            let mut speed: Vec<Vec<(f32, f32)>> = vec![Vec::new(); n];
            for r in recorded {
                speed[r.v.index].push((r.t, r.v.speed));
            }
            let curves: Vec<Curve> = speed
                .into_iter()
                .enumerate()
                .take(SHOWN)
                .map(|(k, pts)| {
                    let label = if !ring && k == 0 { "head (scripted)".to_owned() } else { format!("vehicle {k}") };
                    Curve::of_agent(k, label, pts, None)
                })
                .collect();
            plot::time_series(
                &args.out.join(format!("{name}-speed.png")),
                &format!("{name}: speed"),
                "speed (m/s)",
                &curves,
            )?;
        }
    }
    println!("\nwritten to {}", args.out.display());
    Ok(())
}
