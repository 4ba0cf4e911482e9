//! The wire form of an evaluation round.

use crate::drive_test::DriveTestReport;
use crate::evaluator::{Discrimination, RoundResult};
use genepi_proto::{Milestone, pb};

/// The wire form of an evaluation round (and its discrimination checks and driving test, when run;
/// `qualified` only when the closed-loop cases ran).
pub fn evaluation_to_proto(
    r: &RoundResult,
    d: Option<&Discrimination>,
    drive: Option<&DriveTestReport>,
    version: u64,
    learner_step: u64,
    wall_time_s: f64,
) -> pb::EvaluationReport {
    let closed_loop = drive.filter(|t| !t.cases.is_empty());
    pb::EvaluationReport {
        probe_braked_share: drive.map(|t| t.probes.braked_share),
        probe_violation_share: drive.map(|t| t.probes.violation_share),
        probe_free_road_share: drive.map(|t| t.probes.free_road_share),
        probes_passed: drive.map(|t| t.probes.passed),
        drive_collisions: closed_loop.map(|t| t.cases.iter().map(|c| c.collisions + c.scripted_collisions).sum()),
        qualified: closed_loop.map(|t| {
            let collisions = t.cases.iter().map(|c| c.collisions + c.scripted_collisions).sum();
            Milestone::qualifies(r.passed, d.is_some_and(|d| d.passed), t.probes.passed, collisions)
        }),
        milestones: Vec::new(),
        milestone_policy: Vec::new(),
        policy_version: version,
        learner_step,
        mean_score: r.mean_score,
        worst_score: r.worst_score,
        collisions: r.collisions,
        passed: r.passed,
        discriminated: d.map(|d| d.passed),
        free_road_slope: d.and_then(|d| d.slope),
        follower_mean_risk: d
            .map_or_else(Vec::new, |d| d.follower_mean_risk.iter().map(|r| r.unwrap_or(f32::NAN)).collect()),
        wall_time_s,
        seed_mean_score: r.seed_mean_score.clone(),
        seed_collisions: r.seed_collisions.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A round of one seed that passed.
    fn passing_round() -> RoundResult {
        RoundResult {
            mean_score: 0.95,
            worst_score: 0.9,
            collisions: 0,
            passed: true,
            decisions: 10,
            seed_mean_score: vec![0.95],
            seed_collisions: vec![0],
        }
    }

    #[test]
    fn missing_follower_risks_travel_as_nan() {
        let r = passing_round();
        let d = Discrimination {
            follower_risk_threshold: vec![2.0, 1.8],
            follower_mean_risk: vec![Some(1.9), None],
            follower_mean_risk_per_seed: vec![vec![Some(1.9), None]],
            in_band: false,
            ordered: false,
            free_road_desired: vec![],
            free_road_speed: vec![],
            slope: Some(0.9),
            passed: false,
        };
        let p = evaluation_to_proto(&r, Some(&d), None, 3, 300, 12.5);
        assert_eq!((p.policy_version, p.learner_step, p.passed, p.discriminated), (3, 300, true, Some(false)));
        assert_eq!(p.follower_mean_risk[0], 1.9);
        assert!(p.follower_mean_risk[1].is_nan());
        assert!(p.qualified.is_none() && p.probes_passed.is_none(), "no driving test ran");
        assert!(evaluation_to_proto(&r, None, None, 0, 0, 0.0).discriminated.is_none());
    }

    #[test]
    fn qualified_needs_convergence_discrimination_and_the_whole_driving_test() {
        use genepi_actor::IdmDriver;
        let r = passing_round();
        let d = |passed| Discrimination {
            follower_risk_threshold: vec![],
            follower_mean_risk: vec![],
            follower_mean_risk_per_seed: vec![],
            in_band: passed,
            ordered: passed,
            free_road_desired: vec![],
            free_road_speed: vec![],
            slope: Some(1.0),
            passed,
        };
        let base = genepi_sim::SegmentConfig::default();
        let cfg = crate::drive_test::DriveTestConfig { case_seeds: vec![1], ..Default::default() };
        let mut idm = IdmDriver { idm: genepi_sim::Idm::default(), max_acceleration: 5.0 };
        let full = crate::drive_test::drive_test(&cfg, &base, &mut idm, true, None).unwrap();
        let probes = crate::drive_test::drive_test(&cfg, &base, &mut idm, false, None).unwrap();
        let p = evaluation_to_proto(&r, Some(&d(true)), Some(&full), 1, 1, 1.0);
        assert_eq!((p.qualified, p.probes_passed, p.drive_collisions), (Some(true), Some(true), Some(0)));
        assert_eq!(p.probe_braked_share, Some(1.0));
        // Probes alone never qualify; nor does a policy that does not discriminate.
        let p = evaluation_to_proto(&r, Some(&d(true)), Some(&probes), 1, 1, 1.0);
        assert_eq!((p.qualified, p.probes_passed, p.drive_collisions), (None, Some(true), None));
        assert_eq!(evaluation_to_proto(&r, Some(&d(false)), Some(&full), 1, 1, 1.0).qualified, Some(false));
        let failed = RoundResult { passed: false, ..r.clone() };
        assert_eq!(evaluation_to_proto(&failed, Some(&d(true)), Some(&full), 1, 1, 1.0).qualified, Some(false));
    }
}
