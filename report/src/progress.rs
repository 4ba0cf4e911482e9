//! The live line of `genepi train`: throughput, the latest evaluation round, and what the run waits for
//! next (the replay filling up, the first round, or the next milestone with the figure that holds it
//! back, the time to the next round, and the time to the milestone at the rate the rounds so far
//! moved that figure).

use genepi_proto::{Milestone, pb};
use genepi_run::Progress;
use genepi_run::config::Config;

/// Evaluation rounds a trend is fitted on.
const TREND_ROUNDS: usize = 4;

/// What the line needs from the run's config.
#[derive(Debug, Clone)]
pub struct Goals {
    every_s: f64,
    pass_score: f32,
    min_replay: u64,
    discrimination: bool,
    qualification: bool,
    slope: (f32, f32),
    risk_band: (f32, f32),
    min_braked_share: f32,
    max_violation_share: f32,
    max_s: f64,
}

impl Goals {
    /// The goals `cfg` sets.
    pub fn of(cfg: &Config) -> Self {
        Self {
            every_s: cfg.eval.every_s,
            pass_score: cfg.eval.pass_score,
            min_replay: cfg.replay.rate_limiter.min_size_to_sample,
            discrimination: cfg.eval.discrimination,
            qualification: cfg.eval.qualification,
            slope: (cfg.eval.slope_min, cfg.eval.slope_max),
            risk_band: (cfg.eval.risk_band_below, cfg.eval.risk_band_above),
            min_braked_share: cfg.drive_test.min_braked_share,
            max_violation_share: cfg.drive_test.max_violation_share,
            max_s: cfg.run.max_minutes * 60.0,
        }
    }
}

/// One figure a milestone waits for: its value, the bar, and whether higher is better.
struct Gap {
    what: &'static str,
    value: f64,
    bar: f64,
    higher_is_better: bool,
}

impl Gap {
    fn met(&self) -> bool {
        if self.higher_is_better { self.value >= self.bar } else { self.value <= self.bar }
    }
}

/// The live display of a run: a spinner with [`Watch::line`] redrawn at most once a second, or, when
/// quiet (or when stderr is not a terminal), that line as a log line every 10 s.
pub struct Display {
    bar: indicatif::ProgressBar,
    watch: Watch,
    quiet: bool,
    last: f64,
    last_log: f64,
}

impl Display {
    /// A display for a run with these goals; `quiet` logs instead of drawing.
    pub fn new(goals: Goals, quiet: bool) -> Self {
        let bar = if quiet { indicatif::ProgressBar::hidden() } else { indicatif::ProgressBar::new_spinner() };
        if let Ok(style) = indicatif::ProgressStyle::with_template("{spinner} [{elapsed_precise}] {msg}") {
            bar.set_style(style);
        }
        bar.enable_steady_tick(std::time::Duration::from_millis(200));
        let quiet = quiet || bar.is_hidden();
        Self { bar, watch: Watch::new(goals), quiet, last: 0.0, last_log: 0.0 }
    }

    /// Shows `p` (at most once a second).
    pub fn update(&mut self, p: &Progress) {
        if p.elapsed_s - self.last < 1.0 && self.last != 0.0 {
            return;
        }
        self.last = p.elapsed_s;
        let msg = self.watch.line(p);
        if self.quiet && p.elapsed_s - self.last_log >= 10.0 {
            tracing::info!("{}", one_line(&msg));
            self.last_log = p.elapsed_s;
        }
        self.bar.set_message(msg);
    }

    /// Clears the display.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// The live line's memory: throughput since the last line, and the rounds seen.
#[derive(Debug, Clone)]
pub struct Watch {
    goals: Goals,
    last: (f64, u64, u64),
    /// `(seconds, round)` of the last rounds seen, newest last.
    rounds: Vec<(f64, pb::EvaluationReport)>,
}

impl Watch {
    /// A watch for a run with these goals.
    pub fn new(goals: Goals) -> Self {
        Self { goals, last: (0.0, 0, 0), rounds: Vec::new() }
    }

    /// The two lines for `p`: `[milestone] step … | decisions/s | replay | latest round`, and below it,
    /// indented, what the run waits for (join them with [`one_line`] for a log).
    pub fn line(&mut self, p: &Progress) -> String {
        let dt = (p.elapsed_s - self.last.0).max(1e-3);
        let sps = p.learner_steps.saturating_sub(self.last.1) as f64 / dt;
        let dps = p.decisions.saturating_sub(self.last.2) as f64 / dt;
        self.last = (p.elapsed_s, p.learner_steps, p.decisions);
        if let Some(e) = &p.latest
            && self.rounds.last().is_none_or(|(_, r)| r.learner_step != e.learner_step)
        {
            self.rounds.push((p.elapsed_s, e.clone()));
            if self.rounds.len() > TREND_ROUNDS {
                self.rounds.remove(0);
            }
        }
        let eval = match &p.latest {
            Some(e) => round_figures(e),
            None => "eval: -".into(),
        };
        format!(
            "[{}] step {} ({sps:.0}/s) | {dps:.0} decisions/s | replay {} | {eval}\n  {}",
            p.milestone.map_or("training", Milestone::name),
            p.learner_steps,
            p.replay_size,
            self.next(p)
        )
    }

    /// What the run waits for.
    fn next(&self, p: &Progress) -> String {
        if p.learner_steps == 0 {
            return format!("waiting for replay to hold {} transitions ({} now)", self.goals.min_replay, p.replay_size);
        }
        let Some((t_last, last)) = self.rounds.last() else {
            let first = (self.goals.every_s - p.elapsed_s).max(0.0);
            return format!("first evaluation round in ~{first:.0} s");
        };
        let next_round = (t_last + self.goals.every_s - p.elapsed_s).max(0.0);
        let Some((milestone, gaps)) = self.waiting_for(p.milestone, last) else {
            return "every milestone reached".into();
        };
        let open: Vec<&Gap> = gaps.iter().filter(|g| !g.met()).collect();
        let figures = if open.is_empty() {
            "its figures pass: waiting for the next round".to_owned()
        } else {
            open.iter().map(|g| describe_gap(g)).collect::<Vec<_>>().join(", ")
        };
        // The slowest open figure sets the time; one without a trend leaves the time unknown.
        let etas: Option<Vec<f64>> = open.iter().map(|g| self.eta(g, p.elapsed_s)).collect();
        let eta = match etas.map(|e| e.into_iter().reduce(f64::max)) {
            _ if open.is_empty() => String::new(),
            Some(Some(s)) if p.elapsed_s + s > self.goals.max_s => {
                " (not within the time limit at this rate)".to_owned()
            }
            Some(Some(s)) => format!(" (~{s:.0} s at this rate)"),
            _ => " (no trend yet)".to_owned(),
        };
        format!("next: {milestone}: {figures}{eta}; next round in ~{next_round:.0} s")
    }

    /// The milestone after `reached` (none: still training) and the figures it needs, from round `e`.
    fn waiting_for(&self, reached: Option<Milestone>, e: &pb::EvaluationReport) -> Option<(Milestone, Vec<Gap>)> {
        let g = &self.goals;
        let worst_seed = e.seed_mean_score.iter().copied().fold(f32::INFINITY, f32::min);
        let collisions: u32 = e.seed_collisions.iter().sum();
        match reached {
            None => Some((
                Milestone::Converged,
                vec![
                    Gap {
                        what: "worst seed's mean score",
                        value: if worst_seed.is_finite() { worst_seed as f64 } else { e.mean_score as f64 },
                        bar: g.pass_score as f64,
                        higher_is_better: true,
                    },
                    Gap { what: "collisions", value: collisions as f64, bar: 0.0, higher_is_better: false },
                ],
            )),
            Some(Milestone::Converged) if g.discrimination => {
                let mut gaps = Vec::new();
                if let Some(slope) = e.free_road_slope {
                    // One side of the band at a time: the side the slope is on.
                    let (lo, hi) = g.slope;
                    let above = slope > hi;
                    gaps.push(Gap {
                        what: "free-road slope",
                        value: slope as f64,
                        bar: if above { hi as f64 } else { lo as f64 },
                        higher_is_better: !above,
                    });
                }
                if !e.follower_mean_risk.is_empty() {
                    let (below, above) = g.risk_band;
                    let deltas = &genepi_sim::scenario::HETEROGENEITY_RISK[1..];
                    let in_band = e
                        .follower_mean_risk
                        .iter()
                        .zip(deltas)
                        .filter(|&(&r, &d)| r >= d as f32 - below && r <= d as f32 + above)
                        .count();
                    gaps.push(Gap {
                        what: "followers with their mean risk in band",
                        value: in_band as f64,
                        bar: e.follower_mean_risk.len().min(deltas.len()) as f64,
                        higher_is_better: true,
                    });
                }
                if gaps.is_empty() {
                    gaps.push(Gap { what: "discrimination checks run", value: 0.0, bar: 1.0, higher_is_better: true });
                }
                Some((Milestone::Discriminated, gaps))
            }
            Some(Milestone::Converged | Milestone::Discriminated) if g.qualification => {
                let probes = [
                    ("dangerous probes braked", e.probe_braked_share, g.min_braked_share, true),
                    ("monotonicity violations", e.probe_violation_share, g.max_violation_share, false),
                ];
                let mut gaps: Vec<Gap> = probes
                    .into_iter()
                    .filter_map(|(what, value, bar, higher_is_better)| {
                        value.map(|v| Gap { what, value: v as f64, bar: bar as f64, higher_is_better })
                    })
                    .collect();
                if let Some(c) = e.drive_collisions {
                    gaps.push(Gap {
                        what: "closed-loop case collisions",
                        value: c as f64,
                        bar: 0.0,
                        higher_is_better: false,
                    });
                } else if reached == Some(Milestone::Discriminated) || !g.discrimination {
                    gaps.push(Gap { what: "closed-loop cases run", value: 0.0, bar: 1.0, higher_is_better: true });
                }
                Some((Milestone::Qualified, gaps))
            }
            _ => None,
        }
    }

    /// Seconds until `gap` closes at the rate the last rounds moved it (least squares over them), from
    /// `now`; none when it has not moved towards its bar.
    fn eta(&self, gap: &Gap, now: f64) -> Option<f64> {
        let points: Vec<(f64, f64)> = self
            .rounds
            .iter()
            .filter_map(|(t, e)| self.figures(e).into_iter().find(|g| g.what == gap.what).map(|g| (*t, g.value)))
            .collect();
        if points.len() < 2 {
            return None;
        }
        let n = points.len() as f64;
        let (mt, mv) = (points.iter().map(|p| p.0).sum::<f64>() / n, points.iter().map(|p| p.1).sum::<f64>() / n);
        let var: f64 = points.iter().map(|p| (p.0 - mt).powi(2)).sum();
        if var <= 0.0 {
            return None;
        }
        let slope = points.iter().map(|p| (p.0 - mt) * (p.1 - mv)).sum::<f64>() / var;
        let towards = if gap.higher_is_better { slope } else { -slope };
        if towards <= 0.0 {
            return None;
        }
        let t_last = points.last().map_or(now, |p| p.0);
        Some(((gap.bar - gap.value).abs() / towards - (now - t_last)).max(0.0))
    }

    /// Every figure round `e` carries, whichever milestone it was waiting for (a trend may span rounds
    /// before and after a milestone).
    fn figures(&self, e: &pb::EvaluationReport) -> Vec<Gap> {
        [None, Some(Milestone::Converged), Some(Milestone::Discriminated)]
            .into_iter()
            .filter_map(|m| self.waiting_for(m, e))
            .flat_map(|(_, gaps)| gaps)
            .collect()
    }
}

/// [`Watch::line`]'s two lines as one.
pub fn one_line(lines: &str) -> String {
    lines.replace("\n  ", " | ")
}

fn describe_gap(g: &Gap) -> String {
    let share = g.what.contains("probes") || g.what.contains("violations");
    let (value, bar) = if share {
        (format!("{:.1} %", 100.0 * g.value), format!("{:.1} %", 100.0 * g.bar))
    } else if g.bar.fract() == 0.0 && g.value.fract() == 0.0 {
        (format!("{}", g.value), format!("{}", g.bar))
    } else {
        (format!("{:.3}", g.value), format!("{:.3}", g.bar))
    };
    let rel = if g.higher_is_better { "≥" } else { "≤" };
    format!("{} {value} (needs {rel} {bar})", g.what)
}

fn round_figures(e: &pb::EvaluationReport) -> String {
    let d = e.free_road_slope.map_or(String::new(), |s| format!(" slope {s:.2}"));
    let probes = e.probe_braked_share.map_or(String::new(), |b| {
        format!(" brakes {:.1}% mono {:.1}%", 100.0 * b, 100.0 * e.probe_violation_share.unwrap_or(f32::NAN))
    });
    let cases = e.drive_collisions.map_or(String::new(), |c| format!(" cases coll {c}"));
    format!(
        "eval@{}: mean {:.3} worst {:.3} coll {}{d}{probes}{cases}",
        e.learner_step, e.mean_score, e.worst_score, e.collisions
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn progress(t: f64, steps: u64, milestone: Option<Milestone>, latest: Option<pb::EvaluationReport>) -> Progress {
        Progress { elapsed_s: t, learner_steps: steps, decisions: 0, replay_size: 5000, latest, milestone }
    }

    fn round(step: u64, seeds: &[f32]) -> pb::EvaluationReport {
        pb::EvaluationReport {
            learner_step: step,
            mean_score: seeds.iter().sum::<f32>() / seeds.len() as f32,
            seed_mean_score: seeds.to_vec(),
            seed_collisions: vec![0; seeds.len()],
            ..Default::default()
        }
    }

    fn watch() -> Watch {
        Watch::new(Goals::of(&Config::default()))
    }

    #[test]
    fn before_learning_it_waits_for_replay_then_for_the_first_round() {
        let mut w = watch();
        let line = w.line(&progress(1.0, 0, None, None));
        assert!(line.contains("waiting for replay to hold"), "{line}");
        let line = w.line(&progress(2.0, 50, None, None));
        assert!(line.contains("first evaluation round in ~"), "{line}");
    }

    #[test]
    fn the_time_to_convergence_follows_the_worst_seed_s_rate() {
        let mut w = watch();
        let every = w.goals.every_s;
        let bar = w.goals.pass_score;
        // The worst seed gains 0.1 per round: from 0.1 below the bar, one more round.
        w.line(&progress(every, 100, None, Some(round(100, &[bar - 0.3, 0.95]))));
        w.line(&progress(2.0 * every, 200, None, Some(round(200, &[bar - 0.2, 0.95]))));
        let line = w.line(&progress(3.0 * every, 300, None, Some(round(300, &[bar - 0.1, 0.95]))));
        assert!(line.contains("next: converged: worst seed's mean score"), "{line}");
        assert!(line.contains(&format!("(~{every:.0} s at this rate)")), "{line}");
        // A collision besides the rising score: that figure has no trend, so no time.
        let mut w = watch();
        let mut e = round(100, &[bar - 0.2]);
        w.line(&progress(every, 100, None, Some(e.clone())));
        e = round(200, &[bar - 0.1]);
        e.seed_collisions = vec![1];
        let line = w.line(&progress(2.0 * every, 200, None, Some(e)));
        assert!(line.contains("collisions 1 (needs ≤ 0)") && line.contains("(no trend yet)"), "{line}");
        // A score that falls gives no time.
        let mut w = watch();
        w.line(&progress(every, 100, None, Some(round(100, &[bar - 0.1]))));
        let line = w.line(&progress(2.0 * every, 200, None, Some(round(200, &[bar - 0.2]))));
        assert!(line.contains("(no trend yet)"), "{line}");
    }

    #[test]
    fn after_convergence_it_names_the_discrimination_check_that_fails() {
        let mut w = watch();
        let (lo, _) = w.goals.slope;
        let mut e = round(500, &[0.95]);
        e.free_road_slope = Some(lo - 0.5);
        e.follower_mean_risk = genepi_sim::scenario::HETEROGENEITY_RISK[1..].iter().map(|&d| d as f32).collect();
        let line = w.line(&progress(30.0, 500, Some(Milestone::Converged), Some(e)));
        assert!(line.contains("next: discriminated: free-road slope"), "{line}");
        assert!(!line.contains("followers"), "every follower is in band: {line}");
    }

    #[test]
    fn after_convergence_it_names_the_driving_test_figures_that_fail() {
        let mut w = watch();
        let mut e = round(500, &[0.95]);
        e.discriminated = Some(true);
        e.probe_braked_share = Some(0.9);
        e.probe_violation_share = Some(0.0);
        let line = w.line(&progress(30.0, 500, Some(Milestone::Discriminated), Some(e.clone())));
        assert!(line.contains("next: qualified: dangerous probes braked 90.0 %"), "{line}");
        assert!(!line.contains("monotonicity violations"), "{line}");
        assert!(line.contains("closed-loop cases run"), "{line}");
        e.qualified = Some(true);
        let line = w.line(&progress(40.0, 600, Some(Milestone::Qualified), Some(e)));
        assert!(line.contains("every milestone reached"), "{line}");
    }
}
