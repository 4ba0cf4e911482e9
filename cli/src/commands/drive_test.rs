//! `genepi drive-test`: the driving test (docs/ROAD.md, "Qualified") of a saved policy or of IDM: state
//! probes and closed-loop cases with a verdict each, a table, JSON, and time–space figures of the cases.

use crate::plot::{self, Trajectory};
use crate::table::{Table, opt};
use anyhow::{Context, Result, bail};
use genepi_actor::{Driver, IdmDriver, PolicyDriver};
use genepi_learner::checkpoint::load_policy;
use genepi_qualify::drive_test::{CaseTrace, DriveTestConfig, DriveTestReport, drive_test};
use genepi_run::config::{Config, Profile};
use std::path::{Path, PathBuf};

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
            if let Some(t) = &set.training {
                road.road.speed_limit = t.speed_limit;
                road.road.max_acceleration = t.max_acceleration;
                road.road.decision_interval_s = t.decision_interval_s;
            }
            road.observation.layout = set.layout();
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
        std::fs::write(p, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
        println!("report written to {}", p.display());
    }
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        for (name, trace) in &traces {
            let path = dir.join(format!("{name}.png"));
            let title = format!("{}: {name} (seed {})", report.driver, cfg.drive_test.case_seeds[0]);
            draw(&path, &title, trace)?;
        }
        println!("figures written to {}", dir.display());
    }
    if !report.passed {
        bail!("{} did not pass the driving test", report.driver);
    }
    Ok(())
}

/// The report as two tables and a verdict.
pub fn render(r: &DriveTestReport, cfg: &DriveTestConfig) -> String {
    let p = &r.probes;
    let verdict = |ok: bool| if ok { "pass" } else { "FAIL" };
    let mut t = Table::new(["probe", "measured", "bar", "verdict"]);
    t.row([
        format!("closing with ER > 2δ, braked ({} states)", p.dangerous),
        format!("{:.2} %", 100.0 * p.braked_share),
        format!("≥ {:.0} %", 100.0 * cfg.min_braked_share),
        verdict(p.braked_share >= cfg.min_braked_share).into(),
    ]);
    t.row([
        format!("monotonicity violations ({} pairs)", p.gap_pairs + p.leader_speed_pairs),
        format!(
            "{:.2} % (gap {}, leader speed {})",
            100.0 * p.violation_share,
            p.gap_violations,
            p.leader_speed_violations
        ),
        format!("≤ {:.0} %", 100.0 * cfg.max_violation_share),
        verdict(p.violation_share <= cfg.max_violation_share).into(),
    ]);
    t.row([
        format!("free road: below v* accelerate, above decelerate ({} states)", p.free_road),
        format!("{:.2} %", 100.0 * p.free_road_share),
        format!("≥ {:.0} %", 100.0 * cfg.min_free_road_share),
        verdict(p.free_road_share >= cfg.min_free_road_share).into(),
    ]);
    let mut out = format!("driving test of {} ({} probe states)\n\n{}", r.driver, p.states, t.render());
    if !p.unbraked_examples.is_empty() {
        out += "\ndangerous probes answered without braking (worst first):\n";
        for e in p.unbraked_examples.iter().take(5) {
            out += &format!(
                "  v {:.0} m/s, gap {} m, leader {} m/s, δ {:.1}, v* {:.1}: {:+.2} m/s²\n",
                e.speed,
                e.gap.map_or("-".into(), |g| format!("{g:.0}")),
                e.leader_speed.map_or("-".into(), |v| format!("{v:.0}")),
                e.risk_threshold,
                e.desired_speed,
                e.acceleration
            );
        }
    }
    if !p.violation_examples.is_empty() {
        out += "\nlargest monotonicity violations (shorter gap or slower leader → higher acceleration):\n";
        for [a, b] in p.violation_examples.iter().take(5) {
            let f = |e: &genepi_qualify::drive_test::ProbeExample| {
                format!(
                    "gap {} m, leader {} m/s: {:+.2}",
                    e.gap.map_or("-".into(), |g| format!("{g:.0}")),
                    e.leader_speed.map_or("-".into(), |v| format!("{v:.0}")),
                    e.acceleration
                )
            };
            out += &format!(
                "  v {:.0} m/s, δ {:.1}, v* {:.1}: {}  vs  {}\n",
                a.speed,
                a.risk_threshold,
                a.desired_speed,
                f(a),
                f(b)
            );
        }
    }
    if !r.cases.is_empty() {
        let mut c = Table::new([
            "case",
            "episodes",
            "collisions",
            "scripted coll.",
            "min TTC s",
            "ER > δ",
            "mean |v − v*| m/s",
            "trips done",
            "verdict",
        ]);
        for k in &r.cases {
            c.row([
                k.name.clone(),
                k.episodes.to_string(),
                k.collisions.to_string(),
                k.scripted_collisions.to_string(),
                opt(k.min_ttc_s, 2),
                format!("{:.1} %", 100.0 * k.share_over_risk),
                format!("{:.2}", k.mean_abs_speed_error),
                format!("{:.0} %", 100.0 * k.exited_share),
                verdict(k.passed).into(),
            ]);
        }
        out += &format!("\nclosed-loop cases (noise-free):\n{}", c.render());
    }
    if let Some(share) = r.envelope_share {
        out += &format!("\nthe safety envelope lowered {:.2} % of the cases' actions\n", 100.0 * share);
    }
    out += &format!("\nverdict: {}\n", if r.passed { "PASS" } else { "FAIL" });
    out
}

fn draw(path: &Path, title: &str, trace: &CaseTrace) -> Result<()> {
    let slots = trace.samples.iter().map(|s| s.1 as usize + 1).max().unwrap_or(0);
    let mut tracks: Vec<Trajectory> = vec![Vec::new(); slots];
    for &(t, slot, x, v, _) in &trace.samples {
        tracks[slot as usize].push((t, x, v));
    }
    plot::time_space(path, title, &tracks, trace.length_m)
}
