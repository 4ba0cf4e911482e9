//! Episode and evaluation reports as the learner takes them: every field checked (a report is client
//! input), and the milestones judged by the learner itself from the figures a round carries, never
//! from the flags a client sets.

use genepi_proto::{Milestone, pb};
use serde::{Deserialize, Serialize};

/// Longest `source` name, bytes.
pub const MAX_SOURCE_BYTES: usize = 128;
/// Most decisions one report may add (an actor reports about once a second; a billion decisions in a
/// second is no real actor).
pub const MAX_DECISIONS_PER_REPORT: u64 = 1_000_000_000;
/// Most agents one episode report may list.
pub const MAX_AGENTS_PER_EPISODE: usize = 100_000;
/// Most seeds or followers an evaluation round may list.
pub const MAX_EVAL_ENTRIES: usize = 10_000;

/// What convergence means to the learner (docs/ROAD.md, "What converged means"): the bar every seed's mean
/// agent score must reach with no collision, over this many evaluation seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Criteria {
    /// The bar.
    pub pass_score: f32,
    /// Evaluation seeds a round must report.
    pub seeds: usize,
}

impl Default for Criteria {
    fn default() -> Self {
        Self { pass_score: 0.9, seeds: 5 }
    }
}

fn invalid(field: impl std::fmt::Display, problem: impl std::fmt::Display) -> tonic::Status {
    tonic::Status::invalid_argument(format!("{field}: {problem}"))
}

fn finite(field: &str, v: f32) -> Result<(), tonic::Status> {
    if v.is_finite() { Ok(()) } else { Err(invalid(field, format!("{v} is not a finite number"))) }
}

fn share(field: &str, v: f32) -> Result<(), tonic::Status> {
    if (0.0..=1.0).contains(&v) { Ok(()) } else { Err(invalid(field, format!("{v} is not a share in [0, 1]"))) }
}

/// Checks a report's every field; the error names the field.
pub fn validate(r: &pb::EpisodeReport) -> Result<(), tonic::Status> {
    if r.source.len() > MAX_SOURCE_BYTES {
        return Err(invalid("source", format!("is {} bytes, at most {MAX_SOURCE_BYTES}", r.source.len())));
    }
    if r.source.chars().any(char::is_control) {
        return Err(invalid("source", "contains control characters"));
    }
    if r.decisions > MAX_DECISIONS_PER_REPORT {
        return Err(invalid("decisions", format!("{} is above {MAX_DECISIONS_PER_REPORT} per report", r.decisions)));
    }
    if r.episode.is_some() && r.evaluation.is_some() {
        return Err(invalid("episode", "a report carries an episode or an evaluation, not both"));
    }
    if let Some(e) = &r.episode {
        validate_episode(e)?;
    }
    if let Some(ev) = &r.evaluation {
        validate_evaluation(ev)?;
    }
    if let Some(a) = &r.account {
        crate::accounting::validate(a).map_err(tonic::Status::invalid_argument)?;
    }
    Ok(())
}

fn validate_episode(e: &pb::EpisodeMetrics) -> Result<(), tonic::Status> {
    if e.agents.len() > MAX_AGENTS_PER_EPISODE {
        return Err(invalid("episode.agents", format!("{} agents, at most {MAX_AGENTS_PER_EPISODE}", e.agents.len())));
    }
    for (i, a) in e.agents.iter().enumerate() {
        let f = |name: &str| format!("episode.agents[{i}].{name}");
        for (name, v) in [
            ("score", a.score),
            ("trip_time_s", a.trip_time_s),
            ("mean_abs_speed_error", a.mean_abs_speed_error),
            ("desired_speed", a.desired_speed),
            ("risk_threshold", a.risk_threshold),
        ] {
            finite(&f(name), v)?;
        }
        share(&f("share_over_risk"), a.share_over_risk)?;
        for (name, v) in [("min_ttc_s", a.min_ttc_s), ("mean_thw_s", a.mean_thw_s)] {
            if let Some(v) = v {
                finite(&f(name), v)?;
            }
        }
    }
    if let Some(s) = &e.segment {
        for (name, v) in
            [("mean_speed", s.mean_speed), ("throughput_per_hour", s.throughput_per_hour), ("duration_s", s.duration_s)]
        {
            finite(&format!("episode.segment.{name}"), v)?;
        }
    }
    Ok(())
}

fn validate_evaluation(ev: &pb::EvaluationReport) -> Result<(), tonic::Status> {
    finite("evaluation.mean_score", ev.mean_score)?;
    finite("evaluation.worst_score", ev.worst_score)?;
    if let Some(s) = ev.free_road_slope {
        finite("evaluation.free_road_slope", s)?;
    }
    for (name, len) in [
        ("seed_mean_score", ev.seed_mean_score.len()),
        ("seed_collisions", ev.seed_collisions.len()),
        ("follower_mean_risk", ev.follower_mean_risk.len()),
        ("milestones", ev.milestones.len()),
    ] {
        if len > MAX_EVAL_ENTRIES {
            return Err(invalid(format!("evaluation.{name}"), format!("{len} entries, at most {MAX_EVAL_ENTRIES}")));
        }
    }
    if ev.seed_mean_score.len() != ev.seed_collisions.len() {
        return Err(invalid(
            "evaluation.seed_collisions",
            format!("{} entries for {} seed scores", ev.seed_collisions.len(), ev.seed_mean_score.len()),
        ));
    }
    for (i, &m) in ev.seed_mean_score.iter().enumerate() {
        finite(&format!("evaluation.seed_mean_score[{i}]"), m)?;
    }
    // One reading per follower of the heterogeneity road, or none (no discrimination check this round).
    let followers = ev.follower_mean_risk.len();
    if followers != 0 && followers != crate::metrics_csv::FOLLOWERS {
        return Err(invalid(
            "evaluation.follower_mean_risk",
            format!(
                "{followers} entries; the heterogeneity road has {} followers (or none)",
                crate::metrics_csv::FOLLOWERS
            ),
        ));
    }
    // NaN marks a follower that never had a leader; an infinity is no reading.
    if let Some(i) = ev.follower_mean_risk.iter().position(|v| v.is_infinite()) {
        return Err(invalid(format!("evaluation.follower_mean_risk[{i}]"), "is infinite"));
    }
    for (name, v) in [
        ("probe_braked_share", ev.probe_braked_share),
        ("probe_violation_share", ev.probe_violation_share),
        ("probe_free_road_share", ev.probe_free_road_share),
    ] {
        if let Some(v) = v {
            share(&format!("evaluation.{name}"), v)?;
        }
    }
    if let Some(m) = ev.milestones.iter().find(|m| Milestone::from_name(m).is_none()) {
        let names: Vec<&str> = Milestone::ALL.iter().map(|m| m.name()).collect();
        return Err(invalid("evaluation.milestones", format!("{m:?} is none of {names:?}")));
    }
    if !ev.milestones.is_empty() && ev.milestone_policy.is_empty() {
        return Err(invalid("evaluation.milestone_policy", "is empty but milestones are named"));
    }
    Ok(())
}

/// Judges a (validated) round against `criteria`, given whether the run had converged and
/// discriminated before it: `passed` is recomputed from the per-seed figures; a round can only
/// discriminate once converged and only qualify once it also discriminates, with its probes passed
/// and no collision in the closed-loop cases. Returns the round with the flags the learner decided.
pub fn judge(
    mut ev: pb::EvaluationReport,
    criteria: &Criteria,
    converged_before: bool,
    discriminated_before: bool,
) -> pb::EvaluationReport {
    let passed = ev.seed_mean_score.len() == criteria.seeds
        && Milestone::converges(&ev.seed_mean_score, &ev.seed_collisions, criteria.pass_score);
    if ev.passed && !passed {
        tracing::warn!(
            seeds = ev.seed_mean_score.len(),
            expected_seeds = criteria.seeds,
            "an evaluation round claimed to pass but its figures do not: not counted"
        );
    }
    ev.passed = passed;
    let converged = converged_before || passed;
    if let Some(d) = ev.discriminated.as_mut() {
        *d = Milestone::discriminates(converged, *d);
    }
    let discriminated = discriminated_before || ev.discriminated == Some(true);
    let probes_passed = ev.probes_passed == Some(true);
    if let Some(q) = ev.qualified.as_mut() {
        *q &= ev.drive_collisions.is_some_and(|c| Milestone::qualifies(converged, discriminated, probes_passed, c));
    }
    // Milestones the round names must be ones it reached by the learner's judgement.
    let reached = |m: &str| match Milestone::from_name(m) {
        Some(Milestone::Converged) => passed,
        Some(Milestone::Discriminated) => ev.discriminated == Some(true),
        Some(Milestone::Qualified) => ev.qualified == Some(true),
        None => false,
    };
    let milestones: Vec<String> = ev.milestones.iter().filter(|m| reached(m)).cloned().collect();
    ev.milestones = milestones;
    if ev.milestones.is_empty() {
        ev.milestone_policy = Vec::new();
    }
    ev
}

#[cfg(test)]
mod tests {
    use super::*;

    fn round(means: &[f32], collisions: &[u32]) -> pb::EvaluationReport {
        pb::EvaluationReport {
            mean_score: means.iter().sum::<f32>() / means.len().max(1) as f32,
            seed_mean_score: means.to_vec(),
            seed_collisions: collisions.to_vec(),
            passed: true,
            ..Default::default()
        }
    }

    #[test]
    fn follower_readings_come_one_per_follower_or_not_at_all() {
        let mut ev = round(&[0.9], &[0]);
        validate_evaluation(&ev).unwrap();
        ev.follower_mean_risk = vec![1.9, f32::NAN, 1.7, 1.6];
        validate_evaluation(&ev).unwrap();
        ev.follower_mean_risk = vec![1.9, 1.7];
        let e = validate_evaluation(&ev).unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("evaluation.follower_mean_risk") && e.message().contains("2 entries"), "{e}");
    }

    #[test]
    fn the_learner_judges_from_the_figures_not_the_flag() {
        let c = Criteria { pass_score: 0.9, seeds: 3 };
        assert!(judge(round(&[0.95, 0.93, 0.91], &[0, 0, 0]), &c, false, false).passed);
        // A forged "passed" with a failing seed, a collision, too few seeds, or no figures at all.
        assert!(!judge(round(&[0.95, 0.5, 0.91], &[0, 0, 0]), &c, false, false).passed);
        assert!(!judge(round(&[0.95, 0.93, 0.91], &[0, 1, 0]), &c, false, false).passed);
        assert!(!judge(round(&[0.95, 0.93], &[0, 0]), &c, false, false).passed);
        let forged = pb::EvaluationReport {
            mean_score: -1.0,
            collisions: 50,
            passed: true,
            discriminated: Some(true),
            qualified: Some(true),
            milestones: vec![Milestone::Converged.to_string(), Milestone::Qualified.to_string()],
            milestone_policy: vec![1, 2, 3],
            ..Default::default()
        };
        let j = judge(forged, &c, false, false);
        assert!(!j.passed && j.discriminated == Some(false) && j.qualified == Some(false));
        assert!(j.milestones.is_empty() && j.milestone_policy.is_empty());
    }

    #[test]
    fn bad_fields_are_named() {
        let ok = pb::EpisodeReport { source: "actor-1".into(), decisions: 100, ..Default::default() };
        validate(&ok).unwrap();
        let field = |r: pb::EpisodeReport| validate(&r).unwrap_err().message().to_owned();
        let nan = pb::EvaluationReport { mean_score: f32::NAN, ..round(&[1.0], &[0]) };
        assert!(field(pb::EpisodeReport { evaluation: Some(nan), ..ok.clone() }).contains("evaluation.mean_score"));
        let inf = pb::EvaluationReport { worst_score: f32::NEG_INFINITY, ..round(&[1.0], &[0]) };
        assert!(field(pb::EpisodeReport { evaluation: Some(inf), ..ok.clone() }).contains("worst_score"));
        assert!(field(pb::EpisodeReport { decisions: u64::MAX, ..ok.clone() }).contains("decisions"));
        assert!(field(pb::EpisodeReport { source: "x".repeat(1 << 20), ..ok.clone() }).contains("source"));
        let agent = pb::AgentMetrics { score: f32::NAN, ..Default::default() };
        let ep = pb::EpisodeMetrics { agents: vec![pb::AgentMetrics::default(), agent], segment: None };
        assert!(field(pb::EpisodeReport { episode: Some(ep), ..ok.clone() }).contains("episode.agents[1].score"));
        let m = pb::EvaluationReport { milestones: vec!["../../etc".into()], ..round(&[1.0], &[0]) };
        assert!(field(pb::EpisodeReport { evaluation: Some(m), ..ok }).contains("milestones"));
    }
}
