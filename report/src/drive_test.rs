//! The driving test's report: its probe and case tables with a verdict each, the worst probes, and a
//! time–space figure per closed-loop case.

use crate::figure::{self, Trajectory};
use crate::table::{Table, opt};
use genepi_qualify::drive_test::{CaseTrace, DriveTestConfig, DriveTestReport};
use std::path::{Path, PathBuf};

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

/// A time–space figure of each closed-loop case's traced episode in `dir` (`<case>.png`, titled with
/// the driver and `seed`); the files written.
pub fn case_figures(
    dir: &Path,
    driver: &str,
    seed: u64,
    traces: &[(String, CaseTrace)],
) -> figure::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    for (name, trace) in traces {
        let slots = trace.samples.iter().map(|s| s.1 as usize + 1).max().unwrap_or(0);
        let mut tracks: Vec<Trajectory> = vec![Vec::new(); slots];
        for &(t, slot, x, v, _) in &trace.samples {
            tracks[slot as usize].push((t, x, v));
        }
        let path = dir.join(format!("{name}.png"));
        figure::time_space(&path, &format!("{driver}: {name} (seed {seed})"), &tracks, trace.length_m)?;
        written.push(path);
    }
    Ok(written)
}
