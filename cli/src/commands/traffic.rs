//! `genepi traffic`: the traffic-flow measurements of `genepi-traffic` (string stability, the
//! fundamental diagram, ring waves, headway/acceleration/jerk distributions) for a saved policy and for
//! IDM, for each population asked for; tables on stdout, CSV, JSON, markdown and figures in `--out`.

use crate::eval::{RING_COLUMNS, ring_cells};
use crate::plot::{self, Curve};
use crate::table::Table;
use anyhow::{Context, Result, bail};
use genepi_actor::{Driver, IdmDriver, PolicyDriver};
use genepi_learner::checkpoint::load_policy;
use genepi_qualify::readings::policy_road;
use genepi_run::config::Config;
use genepi_sim::SegmentConfig;
use genepi_traffic::files::{self, Compared};
use genepi_traffic::stats::Quantiles;
use genepi_traffic::theory::{idm_capacity, idm_equilibrium_at_density};
use genepi_traffic::{Population, TrafficPlan, TrafficReport, measure};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// Flags of `genepi traffic`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrafficArgs {
    /// A saved policy (`policy*.safetensors` of a run, or a learner checkpoint); without it only IDM is
    /// measured.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Leave IDM out (it is measured beside the policy by default, with the config's `[idm]`, for the first
    /// population only: IDM reads v* but not δ, and every population draws the same v*).
    #[arg(long)]
    pub no_idm: bool,
    /// Populations, comma-separated: `mixed` (δ and v* drawn as in training) and `delta=X` (every driver
    /// δ = X, v* drawn as in training).
    #[arg(long, value_delimiter = ',', default_value = "mixed,delta=1,delta=2")]
    pub populations: Vec<Population>,
    /// A smaller plan (fewer densities and disturbances, shorter runs): a first look in seconds.
    #[arg(long, conflicts_with = "plan")]
    pub quick: bool,
    /// The plan as TOML (`[string]`, `[diagram]`, `[[waves]]`, `[human]`; docs/TRAFFIC.md); default: the
    /// full plan.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// TOML config (the road, `[motivation]`, `[idm]`; default: the training defaults; the road's speed
    /// limit, acceleration and decision interval follow the policy).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of every lane's draws (the same for every driver and population).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the figures.
    #[arg(long)]
    pub plot: bool,
    /// The safety envelope of the policy.
    #[command(flatten)]
    pub envelope: crate::flags::EnvelopeArg,
    /// A folder of other models' `diagram.csv`, `waves.csv` and (optionally) `string.csv` in these columns
    /// (SUMO's Krauss and IDM: `python -m genepi.sumo.traffic --out DIR`), shown beside them in the tables
    /// and figures.
    #[arg(long)]
    pub compare: Option<PathBuf>,
}

/// A file-name form of a driver and population: `policy-mixed`, `idm-delta=1`.
fn slug(r: &TrafficReport) -> String {
    let driver = if r.driver.starts_with("policy") { "policy" } else { r.driver.as_str() };
    format!("{driver}-{}", r.population)
}

fn load_plan(args: &TrafficArgs) -> Result<TrafficPlan> {
    if args.quick {
        return Ok(TrafficPlan::quick());
    }
    let Some(path) = &args.plan else { return Ok(TrafficPlan::default()) };
    let text = std::fs::read_to_string(path).with_context(|| format!("reading --plan {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("--plan {}", path.display()))
}

/// Runs `genepi traffic`.
pub fn run(args: &TrafficArgs) -> Result<()> {
    if args.checkpoint.is_none() && args.no_idm {
        bail!("nothing to measure: give --checkpoint, or leave out --no-idm");
    }
    if args.populations.is_empty() {
        bail!("--populations: give at least one");
    }
    let plan = load_plan(args)?;
    let base = Config::load_or_default(args.config.as_deref(), None)?;
    let set = match &args.checkpoint {
        Some(path) => {
            let mut set = load_policy(path, None)?;
            args.envelope.apply(&mut set);
            Some(set)
        }
        None => None,
    };
    let road = match &set {
        Some(set) => policy_road(base.segment(), set),
        None => base.segment(),
    };
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating --out {}", args.out.display()))?;
    let mut drivers: Vec<Box<dyn Driver + '_>> = Vec::new();
    if let Some(set) = &set {
        drivers.push(Box::new(PolicyDriver::new(set)));
    }
    if !args.no_idm {
        drivers.push(Box::new(IdmDriver { idm: base.idm.clone(), max_acceleration: road.road.max_acceleration }));
    }
    let mut reports = Vec::new();
    for driver in &mut drivers {
        // IDM reads v* but not δ, and every population draws the same v*: one population says it all.
        let populations = if driver.layout().is_none() { &args.populations[..1] } else { &args.populations[..] };
        for &population in populations {
            let r = measure(driver.as_mut(), &road, population, &plan, args.seed)?;
            eprintln!(
                "{} / {}: string {:.1} s, diagram {:.1} s, waves {:.1} s, distributions {:.1} s",
                r.driver, r.population, r.seconds[0], r.seconds[1], r.seconds[2], r.seconds[3]
            );
            reports.push(r);
        }
    }
    let compared = match &args.compare {
        Some(dir) => Compared::load(dir).context("--compare")?,
        None => Compared::default(),
    };
    let summary = render(&reports, &compared, &plan, &road, &base);
    print!("{summary}");
    write_files(&args.out, &reports, &plan, &summary)?;
    if args.plot {
        plots(&args.out, &reports, &compared, &road, &base)?;
    }
    println!("\nwritten to {}", args.out.display());
    Ok(())
}

/// IDM's capacity with the config's parameters and the road's speed limit as v0.
fn idm_theory(road: &SegmentConfig, base: &Config) -> genepi_traffic::theory::Equilibrium {
    idm_capacity(&base.idm, road.road.speed_limit as f64, road.road.vehicle_length_m as f64)
}

fn quantiles(q: &Option<Quantiles>, digits: usize) -> String {
    q.map_or("–".into(), |q| {
        format!("{:.d$} [{:.d$}, {:.d$}] ({:.d$}–{:.d$})", q.p50, q.p25, q.p75, q.p5, q.p95, d = digits)
    })
}

/// Every table, as markdown (printed and written to `summary.md`).
fn render(
    reports: &[TrafficReport],
    compared: &Compared,
    plan: &TrafficPlan,
    road: &SegmentConfig,
    base: &Config,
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

    let theory = idm_theory(road, base);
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
        t.row([
            w.driver.clone(),
            w.population.clone(),
            format!("{} on {} m", w.vehicles, w.length_m),
            format!("{:.2}", w.mean_speed),
            format!("{:.0}", w.flow_per_h),
            format!("{:.2}", w.speed_spread),
            format!("{:.2}", w.min_speed),
            w.wave.name().to_owned(),
            w.wave_speed_km_h.map_or("-".to_owned(), |v| format!("{v:.1}")),
            w.collisions.to_string(),
        ]);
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

fn write_files(out: &Path, reports: &[TrafficReport], plan: &TrafficPlan, summary: &str) -> Result<()> {
    let write = |name: &str, text: String| {
        let path = out.join(name);
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    };
    write(
        "traffic.json",
        serde_json::to_string_pretty(&serde_json::json!({"plan": plan, "reports": reports}))? + "\n",
    )?;
    write("summary.md", summary.to_owned())?;
    let csv = files::csv(reports);
    write("string.csv", csv.string)?;
    write("diagram.csv", csv.diagram)?;
    write("waves.csv", csv.waves)?;
    write("ring-samples.csv", csv.samples)?;
    Ok(())
}

fn curve(k: usize, r: &TrafficReport, points: Vec<(f32, f32)>) -> Curve {
    let mut c = Curve::of_agent(k, format!("{}, {}", r.driver, r.population), points, None);
    c.dashed = !r.driver.starts_with("policy");
    c
}

fn plots(
    out: &Path,
    reports: &[TrafficReport],
    compared: &Compared,
    road: &SegmentConfig,
    base: &Config,
) -> Result<()> {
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
            let e = idm_equilibrium_at_density(&base.idm, v0, len, k as f64);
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
    plot::line_chart(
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
    plot::line_chart(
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
        plot::line_chart(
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
            plot::time_space(
                &out.join(format!("ring-{}-{}x{}.png", slug(r), w.vehicles, w.length_m)),
                &format!("{}, {}: {} vehicles on a {} m ring", r.driver, r.population, w.vehicles, w.length_m),
                &plot::ring_laps(w.samples.iter().map(|p| (p.vehicle, p.t, p.position, p.speed)), w.vehicles),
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
        plot::line_chart(
            &out.join(format!("{name}.png")),
            &format!("{name} distribution on the training road (solid: the policy; dashed: IDM)"),
            (x, None),
            "share of samples per bin",
            &curves,
        )?;
    }
    Ok(())
}
