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

/// A point of another model's diagram: density veh/km, flow veh/h, mean speed m/s, collisions.
type ComparedPoint = (f32, f32, f32, u64);

/// Another model's reading of one disturbance: amplitude m/s, frequency Hz, largest ratio, head→tail,
/// undisturbed speed range m/s, smallest gap m, collisions.
type ComparedCell = (f32, f32, f32, f32, f32, f32, u64);

/// Another model's readings, from `--compare`.
#[derive(Debug, Default)]
struct Compared {
    /// `(driver, population)` and its string-stability cells (`string.csv`, when the folder has one).
    strings: Vec<((String, String), Vec<ComparedCell>)>,
    /// `(driver, population)` and its points.
    diagrams: Vec<((String, String), Vec<ComparedPoint>)>,
    /// The waves table's cells, row by row.
    waves: Vec<Vec<String>>,
}

/// Reads `file` as CSV with exactly `header`; its rows.
fn read_csv(file: &Path, header: &str) -> Result<Vec<Vec<String>>> {
    let text = std::fs::read_to_string(file).with_context(|| format!("--compare: reading {}", file.display()))?;
    let mut lines = text.lines();
    let first = lines.next().unwrap_or_default();
    if first != header {
        bail!("--compare: {}: expected the columns `{header}`, found `{first}`", file.display());
    }
    let width = header.split(',').count();
    lines
        .enumerate()
        .filter(|(_, l)| !l.is_empty())
        .map(|(k, l)| {
            let cells: Vec<String> = l.split(',').map(str::to_owned).collect();
            if cells.len() != width {
                bail!("--compare: {} line {}: {} cells, expected {width}", file.display(), k + 2, cells.len());
            }
            Ok(cells)
        })
        .collect()
}

fn number<T: std::str::FromStr>(file: &Path, column: &str, cell: &str) -> Result<T> {
    cell.parse()
        .map_err(|_| anyhow::anyhow!("--compare: {}: column {column}: {cell:?} is not a number", file.display()))
}

const STRING_COLUMNS: &str = "driver,population,amplitude,frequency_hz,head_peak_acceleration,max_ratio,head_to_tail,stable,collisions,min_gap_m,undisturbed_speed_range,ratios";
const DIAGRAM_COLUMNS: &str = "driver,population,density_per_km,vehicles,flow_per_h,mean_speed,speed_spread,collisions";
const WAVES_COLUMNS: &str = "driver,population,vehicles,length_m,mean_speed,flow_per_h,speed_spread,min_speed,wave_forms,stop_and_go,gridlock,wave_speed_km_h,collisions";

/// Appends `item` to the entry of `key`, in first-seen order.
fn group<T>(groups: &mut Vec<((String, String), Vec<T>)>, key: (String, String), item: T) {
    match groups.iter_mut().find(|(k, _)| *k == key) {
        Some((_, items)) => items.push(item),
        None => groups.push((key, vec![item])),
    }
}

fn load_compared(dir: &Path) -> Result<Compared> {
    let mut c = Compared::default();
    let file = dir.join("string.csv");
    if file.exists() {
        for r in read_csv(&file, STRING_COLUMNS)? {
            let f = |column: &str, cell: &str| number::<f32>(&file, column, cell);
            let cell = (
                f("amplitude", &r[2])?,
                f("frequency_hz", &r[3])?,
                f("max_ratio", &r[5])?,
                f("head_to_tail", &r[6])?,
                f("undisturbed_speed_range", &r[10])?,
                f("min_gap_m", &r[9])?,
                number(&file, "collisions", &r[8])?,
            );
            group(&mut c.strings, (r[0].clone(), r[1].clone()), cell);
        }
    }
    let file = dir.join("diagram.csv");
    for r in read_csv(&file, DIAGRAM_COLUMNS)? {
        let key = (r[0].clone(), r[1].clone());
        let point = (
            number(&file, "density_per_km", &r[2])?,
            number(&file, "flow_per_h", &r[4])?,
            number(&file, "mean_speed", &r[5])?,
            number(&file, "collisions", &r[7])?,
        );
        group(&mut c.diagrams, key, point);
    }
    let file = dir.join("waves.csv");
    for r in read_csv(&file, WAVES_COLUMNS)? {
        let f = |column: &str, cell: &str| number::<f32>(&file, column, cell);
        let wave = match (r[8].as_str(), r[9].as_str(), r[10].as_str()) {
            (_, _, "true") => "gridlock",
            (_, "true", _) => "stop-and-go",
            ("true", _, _) => "yes",
            _ => "no",
        };
        let speed = if r[11].is_empty() { "-".to_owned() } else { format!("{:.1}", f("wave_speed_km_h", &r[11])?) };
        c.waves.push(vec![
            r[0].clone(),
            r[1].clone(),
            format!("{} on {} m", r[2], r[3]),
            format!("{:.2}", f("mean_speed", &r[4])?),
            format!("{:.0}", f("flow_per_h", &r[5])?),
            format!("{:.2}", f("speed_spread", &r[6])?),
            format!("{:.2}", f("min_speed", &r[7])?),
            wave.to_owned(),
            speed,
            r[12].clone(),
        ]);
    }
    Ok(c)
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
        Some(dir) => load_compared(dir)?,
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
        let unstable: Vec<String> =
            cells.iter().filter(|c| c.2 > 1.0).map(|c| format!("{} m/s @ {} Hz", c.0, c.1)).collect();
        let worst = cells.iter().max_by(|a, b| a.2.total_cmp(&b.2));
        t.row([
            driver.clone(),
            population.clone(),
            if unstable.is_empty() { "yes".into() } else { format!("no: {}", unstable.join(", ")) },
            worst.map_or("–".into(), |c| format!("{:.3} ({} m/s, {} Hz)", c.2, c.0, c.1)),
            format!("{:.3}", cells.iter().map(|c| c.3).fold(0.0, f32::max)),
            format!("{:.2}", cells.iter().map(|c| c.4).fold(0.0, f32::max)),
            format!("{:.2}", cells.iter().map(|c| c.5).fold(f32::INFINITY, f32::min)),
            cells.iter().map(|c| c.6).sum::<u64>().to_string(),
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
        let best = points.iter().copied().fold((0.0f32, 0.0f32), |b, p| if p.1 > b.1 { (p.0, p.1) } else { b });
        t.row([
            driver.clone(),
            population.clone(),
            format!("{:.0}", best.1),
            format!("{:.1}", best.0),
            points.iter().map(|p| p.3).sum::<u64>().to_string(),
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
    for row in &compared.waves {
        t.row(row.iter().cloned());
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
    let mut s = format!("{STRING_COLUMNS}\n");
    let mut d = format!("{DIAGRAM_COLUMNS}\n");
    let mut w = format!("{WAVES_COLUMNS}\n");
    let mut samples = String::from("driver,population,ring,t,vehicle,position,speed\n");
    for r in reports {
        let (driver, pop) = (&r.driver, r.population);
        for c in &r.string {
            let ratios: Vec<String> = c.ratios.iter().map(|x| format!("{x:.4}")).collect();
            let _ = writeln!(
                s,
                "{driver},{pop},{},{},{:.3},{:.4},{:.4},{},{},{:.3},{:.3},{}",
                c.amplitude,
                c.frequency_hz,
                c.head_peak_acceleration,
                c.max_ratio,
                c.head_to_tail,
                c.stable,
                c.collisions,
                c.min_gap_m,
                c.undisturbed_speed_range,
                ratios.join(";")
            );
        }
        for p in &r.diagram.points {
            let _ = writeln!(
                d,
                "{driver},{pop},{:.2},{},{:.1},{:.3},{:.3},{}",
                p.density_per_km, p.vehicles, p.flow_per_h, p.mean_speed, p.speed_spread, p.collisions
            );
        }
        for x in &r.waves {
            let _ = writeln!(
                w,
                "{driver},{pop},{},{},{:.3},{:.1},{:.3},{:.3},{},{},{},{},{}",
                x.vehicles,
                x.length_m,
                x.mean_speed,
                x.flow_per_h,
                x.speed_spread,
                x.min_speed,
                x.wave_forms,
                x.stop_and_go,
                x.gridlock,
                x.wave_speed_km_h.map_or(String::new(), |c| format!("{c:.2}")),
                x.collisions
            );
            for p in &x.samples {
                let _ = writeln!(
                    samples,
                    "{driver},{pop},{}x{},{},{},{:.2},{:.3}",
                    x.vehicles, x.length_m, p.t, p.vehicle, p.position, p.speed
                );
            }
        }
    }
    write("string.csv", s)?;
    write("diagram.csv", d)?;
    write("waves.csv", w)?;
    write("ring-samples.csv", samples)?;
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
            points.iter().map(|p| (p.0, p.1)).collect(),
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
            let pts: Vec<(f32, f32)> = cells.iter().filter(|c| c.0 == a).map(|c| (c.1, c.2)).collect();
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
