//! The tables and figures of the traffic measurements (`genepi traffic`): string stability, the
//! fundamental diagram, ring waves and the headway, acceleration and jerk distributions, for each
//! driver and population measured and for other models' files beside them.

use crate::figure::{self, Curve};
use crate::table::{Table, opt};
use genepi_sim::{Idm, SegmentConfig};
use genepi_traffic::files::Compared;
use genepi_traffic::stats::Quantiles;
use genepi_traffic::theory::{idm_capacity, idm_equilibrium_at_density};
use genepi_traffic::{Population, TrafficPlan, TrafficReport, WaveReport};
use std::fmt::Write as _;
use std::path::Path;

/// The columns of a ring reading ([`ring_cells`]), after whatever names the driver.
pub const RING_COLUMNS: [&str; 7] =
    ["mean speed m/s", "flow veh/h", "speed spread m/s", "min speed m/s", "wave", "wave speed km/h", "collisions"];

/// A ring reading as table cells, in [`RING_COLUMNS`]' order.
pub fn ring_cells(w: &WaveReport) -> [String; 7] {
    [
        format!("{:.2}", w.mean_speed),
        format!("{:.0}", w.flow_per_h),
        format!("{:.2}", w.speed_spread),
        format!("{:.2}", w.min_speed),
        w.verdict().to_owned(),
        opt(w.wave_speed_km_h, 1),
        w.collisions.to_string(),
    ]
}

/// A file-name form of a driver and population: `policy-mixed`, `idm-delta=1`.
fn slug(r: &TrafficReport) -> String {
    let driver = if r.driver.starts_with("policy") { "policy" } else { r.driver.as_str() };
    format!("{driver}-{}", r.population)
}

/// IDM's capacity with the config's parameters and the road's speed limit as v0.
fn idm_theory(road: &SegmentConfig, idm: &Idm) -> genepi_traffic::theory::Equilibrium {
    idm_capacity(idm, road.road.speed_limit as f64, road.road.vehicle_length_m as f64)
}

fn quantiles(q: &Option<Quantiles>, digits: usize) -> String {
    q.map_or("–".into(), |q| {
        format!("{:.d$} [{:.d$}, {:.d$}] ({:.d$}–{:.d$})", q.p50, q.p25, q.p75, q.p5, q.p95, d = digits)
    })
}

/// Every table as markdown (what `genepi traffic` prints and writes to `summary.md`); IDM's closed-form
/// capacity with `idm` and the road's speed limit as v0 is a row of the diagram's table.
pub fn summary(
    reports: &[TrafficReport],
    compared: &Compared,
    plan: &TrafficPlan,
    road: &SegmentConfig,
    idm: &Idm,
) -> String {
    let mut out = String::new();
    let mut t = Table::new([
        "driver",
        "population",
        "string stable (every ratio ≤ 1)",
        "largest ratio (amplitude, frequency)",
        "head→tail, worst",
        "undisturbed speed range m/s",
        "min gap m",
        "collisions",
    ]);
    for r in reports {
        let worst = r.string.iter().max_by(|a, b| a.max_ratio.total_cmp(&b.max_ratio));
        let unstable: Vec<String> = r
            .string
            .iter()
            .filter(|c| !c.stable)
            .map(|c| format!("{} m/s @ {} Hz", c.amplitude, c.frequency_hz))
            .collect();
        t.row([
            r.driver.clone(),
            r.population.to_string(),
            if unstable.is_empty() { "yes".into() } else { format!("no: {}", unstable.join(", ")) },
            worst.map_or("–".into(), |c| format!("{:.3} ({} m/s, {} Hz)", c.max_ratio, c.amplitude, c.frequency_hz)),
            format!("{:.3}", r.string.iter().map(|c| c.head_to_tail).fold(0.0, f32::max)),
            format!("{:.2}", r.string.iter().map(|c| c.undisturbed_speed_range).fold(0.0, f32::max)),
            format!("{:.2}", r.string.iter().map(|c| c.min_gap_m).fold(f32::INFINITY, f32::min)),
            r.string.iter().map(|c| c.collisions).sum::<u64>().to_string(),
        ]);
    }
    for ((driver, population), cells) in &compared.strings {
        let unstable: Vec<String> = cells
            .iter()
            .filter(|c| c.max_ratio > 1.0)
            .map(|c| format!("{} m/s @ {} Hz", c.amplitude, c.frequency_hz))
            .collect();
        let worst = cells.iter().max_by(|a, b| a.max_ratio.total_cmp(&b.max_ratio));
        t.row([
            driver.clone(),
            population.clone(),
            if unstable.is_empty() { "yes".into() } else { format!("no: {}", unstable.join(", ")) },
            worst.map_or("–".into(), |c| format!("{:.3} ({} m/s, {} Hz)", c.max_ratio, c.amplitude, c.frequency_hz)),
            format!("{:.3}", cells.iter().map(|c| c.head_to_tail).fold(0.0, f32::max)),
            format!("{:.2}", cells.iter().map(|c| c.undisturbed_speed_range).fold(0.0, f32::max)),
            format!("{:.2}", cells.iter().map(|c| c.min_gap_m).fold(f32::INFINITY, f32::min)),
            cells.iter().map(|c| c.collisions).sum::<u64>().to_string(),
        ]);
    }
    let _ = writeln!(out, "## String stability (platoon behind a disturbed head)\n\n{}", t.markdown());

    let theory = idm_theory(road, idm);
    let mut t = Table::new(["driver", "population", "capacity veh/h", "critical density veh/km", "collisions"]);
    for r in reports {
        t.row([
            r.driver.clone(),
            r.population.to_string(),
            format!("{:.0}", r.diagram.capacity_per_h),
            format!("{:.1}", r.diagram.critical_density_per_km),
            r.diagram.points.iter().map(|p| p.collisions).sum::<u64>().to_string(),
        ]);
    }
    for ((driver, population), points) in &compared.diagrams {
        let best = points
            .iter()
            .fold((0.0f32, 0.0f32), |b, p| if p.flow_per_h > b.1 { (p.density_per_km, p.flow_per_h) } else { b });
        t.row([
            driver.clone(),
            population.clone(),
            format!("{:.0}", best.1),
            format!("{:.1}", best.0),
            points.iter().map(|p| p.collisions).sum::<u64>().to_string(),
        ]);
    }
    t.row([
        "IDM, closed form".into(),
        format!("v0 = {:.2} m/s", road.road.speed_limit),
        format!("{:.0}", theory.flow_per_h),
        format!("{:.1}", theory.density_per_km),
        "–".into(),
    ]);
    let _ = writeln!(out, "## Fundamental diagram (rings of {} m)\n\n{}", plan.diagram.length_m, t.markdown());

    let mut t = Table::new(["driver", "population", "ring"].into_iter().chain(RING_COLUMNS));
    for r in reports {
        for w in &r.waves {
            let ring = format!("{} on {} m", w.vehicles, w.length_m);
            t.row([r.driver.clone(), r.population.to_string(), ring].into_iter().chain(ring_cells(w)));
        }
    }
    for w in &compared.waves {
        let ring = format!("{} on {} m", w.ring.vehicles, w.ring.length_m);
        t.row([w.driver.clone(), w.population.clone(), ring].into_iter().chain(ring_cells(&w.ring)));
    }
    let _ = writeln!(out, "## Ring-road experiment\n\n{}", t.markdown());

    let mut t = Table::new([
        "driver",
        "population",
        "time headway s: median [p25, p75] (p5–p95)",
        "in 1–2 s",
        "< 1 s",
        "acceleration m/s²",
        "braking > 3 m/s²",
        "jerk m/s³",
        "|jerk| > 2",
        "collisions",
    ]);
    for r in reports {
        let h = &r.human;
        t.row([
            r.driver.clone(),
            r.population.to_string(),
            quantiles(&h.time_headway_s, 2),
            format!("{:.1} %", 100.0 * h.headway_share_1_to_2_s),
            format!("{:.1} %", 100.0 * h.headway_share_below_1_s),
            quantiles(&h.acceleration, 2),
            format!("{:.2} %", 100.0 * h.share_braking_over_3),
            quantiles(&h.jerk, 2),
            format!("{:.1} %", 100.0 * h.share_abs_jerk_over_2),
            h.collisions.to_string(),
        ]);
    }
    let _ = writeln!(out, "## Headways, accelerations, jerk (the training road)\n\n{}", t.markdown());
    out
}

fn curve(k: usize, r: &TrafficReport, points: Vec<(f32, f32)>) -> Curve {
    let mut c = Curve::of_agent(k, format!("{}, {}", r.driver, r.population), points, None);
    c.dashed = !r.driver.starts_with("policy");
    c
}

/// The figures in `out`: the fundamental diagram (flow and speed, with IDM's equilibrium for `idm`),
/// string stability per disturbance amplitude, a time–space figure per ring, the distributions.
pub fn figures(
    out: &Path,
    reports: &[TrafficReport],
    compared: &Compared,
    road: &SegmentConfig,
    idm: &Idm,
) -> figure::Result {
    let populations: Vec<Population> = reports.iter().map(|r| r.population).fold(Vec::new(), |mut v, p| {
        if !v.contains(&p) {
            v.push(p);
        }
        v
    });
    // Each population keeps one colour; IDM is dashed.
    let colour = |r: &TrafficReport| populations.iter().position(|&p| p == r.population).unwrap_or(0);
    let mut flow: Vec<Curve> = reports
        .iter()
        .map(|r| curve(colour(r), r, r.diagram.points.iter().map(|p| (p.density_per_km, p.flow_per_h)).collect()))
        .collect();
    let (v0, len) = (road.road.speed_limit as f64, road.road.vehicle_length_m as f64);
    let theory: Vec<(f32, f32)> = (1..=140)
        .map(|k| {
            let e = idm_equilibrium_at_density(idm, v0, len, k as f64);
            (k as f32, e.flow_per_h as f32)
        })
        .collect();
    let mut t = Curve::of_agent(9, "IDM equilibrium, v0 = speed limit".into(), theory, None);
    t.dashed = true;
    flow.push(t);
    for (k, ((driver, population), points)) in compared.diagrams.iter().enumerate() {
        let mut c = Curve::of_agent(
            populations.len() + k,
            format!("{driver}, {population}"),
            points.iter().map(|p| (p.density_per_km, p.flow_per_h)).collect(),
            None,
        );
        c.dashed = true;
        flow.push(c);
    }
    figure::line_chart(
        &out.join("diagram.png"),
        "fundamental diagram on the ring (solid: the policy; dashed: reference models)",
        ("density (veh/km)", Some(0.0)),
        "flow (veh/h)",
        &flow,
    )?;
    let speed: Vec<Curve> = reports
        .iter()
        .map(|r| curve(colour(r), r, r.diagram.points.iter().map(|p| (p.density_per_km, p.mean_speed)).collect()))
        .collect();
    figure::line_chart(
        &out.join("diagram-speed.png"),
        "mean speed on the ring (solid: the policy; dashed: reference models)",
        ("density (veh/km)", Some(0.0)),
        "mean speed (m/s)",
        &speed,
    )?;
    let mut amplitudes: Vec<f32> = reports.iter().flat_map(|r| r.string.iter().map(|c| c.amplitude)).collect();
    amplitudes.sort_by(f32::total_cmp);
    amplitudes.dedup();
    for a in amplitudes {
        let mut curves: Vec<Curve> = reports
            .iter()
            .map(|r| {
                let pts = r.string.iter().filter(|c| c.amplitude == a).map(|c| (c.frequency_hz, c.max_ratio)).collect();
                curve(colour(r), r, pts)
            })
            .collect();
        for (k, ((driver, population), cells)) in compared.strings.iter().enumerate() {
            let pts: Vec<(f32, f32)> =
                cells.iter().filter(|c| c.amplitude == a).map(|c| (c.frequency_hz, c.max_ratio)).collect();
            if !pts.is_empty() {
                let mut c = Curve::of_agent(populations.len() + k, format!("{driver}, {population}"), pts, None);
                c.dashed = true;
                curves.push(c);
            }
        }
        if let Some(c) = curves.first_mut() {
            c.reference = Some(1.0);
        }
        figure::line_chart(
            &out.join(format!("string-{a}.png")),
            &format!(
                "string stability, {a} m/s disturbance: largest follower ratio (≤ 1: stable; dashed: reference models)"
            ),
            ("disturbance frequency (Hz)", Some(0.0)),
            "largest ratio of speed-deviation norms",
            &curves,
        )?;
    }
    for r in reports {
        for w in &r.waves {
            figure::time_space(
                &out.join(format!("ring-{}-{}x{}.png", slug(r), w.vehicles, w.length_m)),
                &format!("{}, {}: {} vehicles on a {} m ring", r.driver, r.population, w.vehicles, w.length_m),
                &figure::ring_laps(w.samples.iter().map(|p| (p.vehicle, p.t, p.position, p.speed)), w.vehicles),
                w.length_m,
            )?;
        }
    }
    type Pick = fn(&TrafficReport) -> Vec<(f32, f32)>;
    let histograms: [(&str, &str, Pick); 3] = [
        ("headway", "time headway (s)", |r| r.human.histograms.time_headway_s.clone()),
        ("acceleration", "acceleration (m/s²)", |r| r.human.histograms.acceleration.clone()),
        ("jerk", "jerk (m/s³)", |r| r.human.histograms.jerk.clone()),
    ];
    for (name, x, pick) in histograms {
        let curves: Vec<Curve> = reports.iter().map(|r| curve(colour(r), r, pick(r))).collect();
        figure::line_chart(
            &out.join(format!("{name}.png")),
            &format!("{name} distribution on the training road (solid: the policy; dashed: IDM)"),
            (x, None),
            "share of samples per bin",
            &curves,
        )?;
    }
    Ok(())
}
