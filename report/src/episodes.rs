//! The tables and figures of `genepi eval`: an episode's per-agent time series (evaluated risk with each
//! agent's δ, speed with each v*, the time–space diagram), the policy and IDM overlaid, the readings of
//! the heterogeneity, queue and human-driver reference scenarios, and the ring and platoon lanes.

use crate::figure::{self, Curve, Trajectory};
use crate::table::{Table, opt};
use crate::traffic::{RING_COLUMNS, ring_cells};
use genepi_qualify::readings::{Episode, QueueReading, Reference, RiskReading};
use genepi_sim::SegmentConfig;
use genepi_traffic::{LaneExperiment, LaneReading, LaneRun};
use std::path::Path;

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

/// The figures of one driver's episode in `out` (`<name>-risk.png`, `<name>-speed.png`,
/// `<name>-time-space.png`); agent k has the same colour in each (and in the comparison).
pub fn episode_figures(out: &Path, name: &str, ep: &Episode, cfg: &SegmentConfig) -> figure::Result {
    let s = Series::of(ep);
    let agents = &ep.metrics.agents;
    let show = agents.len().min(SHOWN);
    let risk_curves: Vec<Curve> = (0..show)
        .filter(|&k| s.risk[k].iter().any(|p| p.1.is_finite()))
        .map(|k| Curve::of_agent(k, agent_label(ep, k), s.risk[k].clone(), Some(agents[k].risk_threshold)))
        .collect();
    figure::time_series(
        &out.join(format!("{name}-risk.png")),
        &format!("{name}: evaluated risk (dashed: each agent's δ)"),
        "evaluated risk",
        &risk_curves,
    )?;
    let speed_curves: Vec<Curve> = (0..show)
        .map(|k| Curve::of_agent(k, agent_label(ep, k), s.speed[k].clone(), Some(agents[k].desired_speed)))
        .collect();
    figure::time_series(
        &out.join(format!("{name}-speed.png")),
        &format!("{name}: speed (dashed: each agent's v*)"),
        "speed (m/s)",
        &speed_curves,
    )?;
    figure::time_space(
        &out.join(format!("{name}-time-space.png")),
        &format!("{name}: time–space diagram"),
        &s.tracks,
        cfg.road.length_m,
    )?;
    Ok(())
}

/// The time–space diagram of every vehicle of `ep`, scripted ones included, on a road of `length_m`.
pub fn time_space(path: &Path, title: &str, ep: &Episode, length_m: f32) -> figure::Result {
    let mut tracks: Vec<Trajectory> = Vec::new();
    for x in &ep.samples {
        let k = x.agent as usize;
        if k >= tracks.len() {
            tracks.resize(k + 1, Vec::new());
        }
        tracks[k].push((x.t, x.x, x.v));
    }
    figure::time_space(path, title, &tracks, length_m)
}

/// The policy and IDM on the same road and seed, overlaid: each agent in its colour, the policy solid
/// and IDM dashed (`comparison-speed.png`, `comparison-risk.png`).
pub fn comparison_figures(out: &Path, policy: &Episode, idm: &Episode) -> figure::Result {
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
        figure::time_series(
            &out.join(format!("comparison-{what}.png")),
            &format!("{what}: learned policy (solid) and IDM (dashed), seed {}", policy.seed),
            unit,
            &curves,
        )?;
    }
    Ok(())
}

/// The heterogeneity readings of the followers (those with a mean evaluated risk).
pub fn risk_table(followers: &[RiskReading]) -> Table {
    Table::new([
        "follower",
        "δ",
        "v* m/s",
        "mean ER once caught up",
        "ER − δ",
        "peak ER − δ",
        "decisions with a leader",
    ])
    .with_rows(followers, |r| {
        [
            r.agent.to_string(),
            format!("{:.2}", r.delta),
            format!("{:.2}", r.desired),
            opt(r.mean_risk, 3),
            opt(r.mean_risk.map(|m| m - r.delta), 3),
            opt(r.peak_risk.map(|m| m - r.delta), 3),
            r.with_leader.to_string(),
        ]
    })
}

/// The standing queue and its discharge, a row per driver and episode.
pub fn queue_table(runs: &[(&str, &Episode, Vec<QueueReading>)]) -> Table {
    let mut t = Table::new([
        "driver",
        "seed",
        "queued",
        "standstill gap m, median [min–max]",
        "start delay s, median [max]",
        "trips done",
    ]);
    for (name, e, q) in runs {
        let mut gaps: Vec<f32> = q.iter().map(|r| r.standstill_gap_m).filter(|g| g.is_finite()).collect();
        let mut delays: Vec<f32> = q.iter().filter_map(|r| r.start_delay_s).collect();
        gaps.sort_by(f32::total_cmp);
        delays.sort_by(f32::total_cmp);
        let median = |v: &[f32]| v.get(v.len() / 2).copied();
        let exited = e.metrics.agents.iter().filter(|a| a.exited).count();
        t.row([
            name.to_string(),
            e.seed.to_string(),
            q.len().to_string(),
            format!("{} [{}–{}]", opt(median(&gaps), 2), opt(gaps.first().copied(), 2), opt(gaps.last().copied(), 2)),
            format!("{} [{}]", opt(median(&delays), 2), opt(delays.last().copied(), 2)),
            format!("{exited}/{}", e.metrics.agents.len()),
        ]);
    }
    t
}

/// The human-driver reference, a row per driver.
pub fn reference_table(rows: &[Reference]) -> Table {
    Table::new([
        "driver",
        "mean speed m/s",
        "throughput veh/h",
        "collisions",
        "min TTC s",
        "ER > δ",
        "mean |v − v*| m/s",
        "mean score",
    ])
    .with_rows(rows, |r| {
        [
            r.driver.clone(),
            format!("{:.2}", r.mean_speed),
            format!("{:.0}", r.throughput_per_hour),
            r.collisions.to_string(),
            opt(r.min_ttc_s, 2),
            format!("{:.1} %", 100.0 * r.share_over_risk),
            format!("{:.2}", r.mean_abs_speed_error),
            format!("{:.3}", r.mean_score),
        ]
    })
}

/// The heading of a lane experiment's table.
pub fn lane_title(experiment: &LaneExperiment, version: u64, seed: u64) -> String {
    match experiment {
        LaneExperiment::Ring(wave) => format!(
            "ring: {} vehicles on {} m ({:.1} veh/km), {} s (the last {} s read), policy version {version}, seed {seed}",
            wave.ring.vehicles,
            wave.ring.length_m,
            wave.ring.density_per_km(),
            wave.duration_s,
            wave.measure_s.min(wave.duration_s)
        ),
        LaneExperiment::Platoon { platoon, .. } => {
            let head = match platoon.disturbance {
                Some(d) => format!(
                    "{} m/s × sin at {} Hz from {} s (peak {:.2} m/s²)",
                    d.amplitude,
                    d.frequency_hz,
                    d.start_s,
                    d.peak_acceleration()
                ),
                None => "no disturbance".to_owned(),
            };
            format!(
                "platoon: a head at {} m/s, {head}, {} followers, policy version {version}, seed {seed}",
                platoon.base_speed, platoon.followers
            )
        }
    }
}

/// A lane reading per driver: a ring's speeds and wave, or a platoon's ratio of each follower to the
/// vehicle ahead and its verdict.
pub fn lane_table(runs: &[LaneRun]) -> Table {
    let ring = matches!(runs.first().map(|r| &r.reading), Some(LaneReading::Ring(_)));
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
    for run in runs {
        let name = run.driver.clone();
        match &run.reading {
            LaneReading::Ring(w) => t.row(std::iter::once(name).chain(ring_cells(w))),
            LaneReading::Platoon(c) => {
                let ratios: Vec<String> = c.ratios.iter().map(|r| format!("{r:.3}")).collect();
                t.row([
                    name,
                    ratios.join(" "),
                    format!("{:.3}", c.max_ratio),
                    format!("{:.3}", c.head_to_tail),
                    if c.stable { "yes" } else { "no" }.to_owned(),
                    format!("{:.2}", c.min_gap_m),
                    c.collisions.to_string(),
                ])
            }
        }
    }
    t
}

/// The figures of one driver's lane in `out` (`<driver>-time-space.png`, `<driver>-speed.png`): on a
/// ring of `ring_length` m a line per vehicle and lap; else the odometer, vehicle 0 the scripted head.
pub fn lane_figures(out: &Path, run: &LaneRun, ring_length: Option<f32>) -> figure::Result {
    let (name, recorded) = (&run.driver, &run.samples);
    let n = recorded.iter().map(|r| r.v.index + 1).max().unwrap_or(0);
    let tracks = if ring_length.is_some() {
        figure::ring_laps(recorded.iter().map(|r| (r.v.index, r.t, r.v.position as f32, r.v.speed)), n)
    } else {
        let mut tracks: Vec<Trajectory> = vec![Vec::new(); n];
        for r in recorded {
            tracks[r.v.index].push((r.t, r.v.odometer as f32, r.v.speed));
        }
        tracks
    };
    let length = ring_length.unwrap_or_else(|| tracks.iter().flatten().map(|p| p.1).fold(0.0, f32::max));
    figure::time_space(
        &out.join(format!("{name}-time-space.png")),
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
            let label =
                if ring_length.is_none() && k == 0 { "head (scripted)".to_owned() } else { format!("vehicle {k}") };
            Curve::of_agent(k, label, pts, None)
        })
        .collect();
    figure::time_series(&out.join(format!("{name}-speed.png")), &format!("{name}: speed"), "speed (m/s)", &curves)
}
