//! The driving test (docs/ROAD.md, "Qualified"): a fixed, seeded battery that any [`Driver`] takes, with a
//! verdict per case: the state probes ([`probes()`]) and the closed-loop cases ([`cases()`]).
//!
//! - **State probes** over a grid of own speed, gap, leader speed, second leader, v* and δ, each built
//!   physically (zone speeds from the leaders' positions) and fed through the one `observe()`:
//!   closing states with ER > 2δ must be answered by braking; with all else fixed, a shorter gap or a
//!   slower leader must never give a higher acceleration (beyond a small tolerance); on a free road a
//!   driver below v* accelerates and one above it decelerates.
//! - **Closed-loop cases** on the simulator, noise-free, several seeds each, built from training-event
//!   families with the case's parameters fixed: a stopped car, a leader braking to a stop, a slow truck,
//!   a stop-and-go wave, dense entry at 1 s headways. Each case says why a collision there is the
//!   driver's fault (`Case::why`).

mod cases;
mod probes;

pub use cases::{Case, CaseReport, CaseTrace, cases, run_case};
pub use probes::{ProbeExample, ProbeReport, probe_state, probes};

use crate::error::{Error, Result};
use genepi_actor::Driver;
use genepi_sim::SegmentConfig;
use serde::{Deserialize, Serialize};

/// The battery and its bars.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveTestConfig {
    /// Probe grid: own speeds, m/s.
    pub speeds: Vec<f32>,
    /// Probe grid: bumper-to-bumper gaps to leader 1, m.
    pub gaps: Vec<f32>,
    /// Probe grid: leader 1 speeds, m/s.
    pub leader_speeds: Vec<f32>,
    /// Probe grid: second leaders as `[gap from leader 1 (m), speed (m/s)]`; a probe without one is always
    /// included.
    pub second_leaders: Vec<[f32; 2]>,
    /// Probe grid: accepted risks δ (beyond training's [1, 2] on purpose).
    pub risk_thresholds: Vec<f32>,
    /// Probe grid: desired speeds as factors of the speed limit.
    pub desired_speed_factors: Vec<f32>,
    /// An acceleration below this counts as braking, m/s².
    pub brake_below_mps2: f32,
    /// A shorter gap or slower leader may give at most this much more acceleration, m/s².
    pub monotonicity_tolerance_mps2: f32,
    /// Free road: speeds within this of v* are not judged, m/s.
    pub free_road_margin_mps: f32,
    /// Pass: share of dangerous probes answered by braking at least this.
    pub min_braked_share: f32,
    /// Pass: share of monotonicity pairs violated at most this.
    pub max_violation_share: f32,
    /// Pass: share of free-road probes answered in the right direction at least this.
    pub min_free_road_share: f32,
    /// Closed-loop cases: seeds, one episode each.
    pub case_seeds: Vec<u64>,
    /// Closed-loop cases: learning agents per episode.
    pub case_agents: usize,
}

impl Default for DriveTestConfig {
    fn default() -> Self {
        Self {
            speeds: vec![0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 33.0, 36.0, 40.0],
            gaps: vec![1.0, 2.0, 4.0, 7.0, 10.0, 15.0, 20.0, 30.0, 45.0, 60.0, 80.0, 120.0, 200.0],
            leader_speeds: vec![0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0],
            second_leaders: vec![[30.0, 20.0], [40.0, 0.0]],
            risk_thresholds: vec![1.0, 1.5, 2.0, 2.5, 3.0],
            desired_speed_factors: vec![0.94, 1.06],
            brake_below_mps2: 0.0,
            monotonicity_tolerance_mps2: 0.1,
            free_road_margin_mps: 1.0,
            min_braked_share: 0.99,
            max_violation_share: 0.01,
            min_free_road_share: 0.99,
            case_seeds: vec![7_000_001, 7_000_002, 7_000_003],
            case_agents: 5,
        }
    }
}

impl DriveTestConfig {
    /// Refuses a battery that cannot judge, naming the field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, problem: &str| Err(Error::Config { field: field.into(), problem: problem.into() });
        let finite_non_negative = |v: &[f32]| v.iter().all(|x| x.is_finite() && *x >= 0.0);
        for (field, v) in [
            ("speeds", &self.speeds),
            ("gaps", &self.gaps),
            ("leader_speeds", &self.leader_speeds),
            ("risk_thresholds", &self.risk_thresholds),
            ("desired_speed_factors", &self.desired_speed_factors),
        ] {
            if v.is_empty() || !finite_non_negative(v) {
                return bad(field, "needs at least one finite value ≥ 0");
            }
        }
        if self.risk_thresholds.iter().chain(&self.desired_speed_factors).any(|&x| x <= 0.0) {
            return bad("risk_thresholds", "δ and v* factors must be positive");
        }
        if self.second_leaders.iter().flatten().any(|x| !(x.is_finite() && *x >= 0.0)) {
            return bad("second_leaders", "gaps and speeds must be finite and ≥ 0");
        }
        for (field, v) in
            [("min_braked_share", self.min_braked_share), ("max_violation_share", self.max_violation_share)]
                .into_iter()
                .chain([("min_free_road_share", self.min_free_road_share)])
        {
            if !(0.0..=1.0).contains(&v) {
                return bad(field, "must be a share in [0, 1]");
            }
        }
        if !(self.monotonicity_tolerance_mps2.is_finite() && self.monotonicity_tolerance_mps2 >= 0.0) {
            return bad("monotonicity_tolerance_mps2", "must be ≥ 0");
        }
        if !self.brake_below_mps2.is_finite() || !self.free_road_margin_mps.is_finite() {
            return bad("brake_below_mps2", "must be finite");
        }
        if self.case_seeds.is_empty() {
            return bad("case_seeds", "needs at least one seed");
        }
        if self.case_agents == 0 {
            return bad("case_agents", "must be at least 1");
        }
        Ok(())
    }
}

/// The whole verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DriveTestReport {
    /// Who took the test.
    pub driver: String,
    /// The probes.
    pub probes: ProbeReport,
    /// The closed-loop cases (empty when only the probes ran).
    pub cases: Vec<CaseReport>,
    /// Share of the closed-loop cases' decisions whose action the driver's safety envelope lowered
    /// (`None`: no envelope, or no cases).
    #[serde(default)]
    pub envelope_share: Option<f32>,
    /// Probes and every case passed.
    pub passed: bool,
}

/// The whole battery on `base`'s road: the probes and, when `closed_loop`, every case. `traces`
/// receives one recorded episode per case when given.
pub fn drive_test(
    cfg: &DriveTestConfig,
    base: &SegmentConfig,
    driver: &mut dyn Driver,
    closed_loop: bool,
    mut traces: Option<&mut Vec<(String, CaseTrace)>>,
) -> Result<DriveTestReport> {
    cfg.validate()?;
    let layout = base.observation.layout;
    if let Some(own) = driver.layout()
        && own != layout
    {
        return Err(Error::Config {
            field: "observation.layout".into(),
            problem: format!("the road builds layout {layout}, and {} reads layout {own}", driver.name()),
        });
    }
    let probes = probes(cfg, &base.road, layout, driver)?;
    let mut reports = Vec::new();
    let before = driver.envelope_counts();
    if closed_loop {
        for case in cases(base, cfg.case_agents) {
            let mut trace = CaseTrace::default();
            let want = traces.is_some();
            reports.push(run_case(cfg, &case, driver, want.then_some(&mut trace))?);
            if let Some(t) = traces.as_deref_mut() {
                t.push((case.name.to_owned(), trace));
            }
        }
    }
    let passed = probes.passed && (!closed_loop || reports.iter().all(|c| c.passed));
    let envelope_share = match (before, driver.envelope_counts()) {
        (Some((d0, e0)), Some((d1, e1))) if closed_loop && d1 > d0 => Some((e1 - e0) as f32 / (d1 - d0) as f32),
        _ => None,
    };
    Ok(DriveTestReport { driver: driver.name(), probes, cases: reports, envelope_share, passed })
}

#[cfg(test)]
mod tests {
    use super::*;
    use genepi_actor::IdmDriver;
    use genepi_sim::{DriverState, Idm, LEADERS, ZONES};

    fn idm() -> IdmDriver {
        IdmDriver { idm: Idm::default(), max_acceleration: 5.0 }
    }

    /// Floors it whatever happens.
    struct AlwaysAccelerate;
    impl Driver for AlwaysAccelerate {
        fn name(&self) -> String {
            "always-accelerate".into()
        }
        fn act(&mut self, _: &[DriverState], _: &[u32], out: &mut [f32]) -> genepi_actor::Result<()> {
            out.fill(1.0);
            Ok(())
        }
    }

    /// IDM that does not see the vehicle ahead.
    struct IgnoresLeader(IdmDriver);
    impl Driver for IgnoresLeader {
        fn name(&self) -> String {
            "ignores-leader".into()
        }
        fn act(&mut self, states: &[DriverState], agents: &[u32], out: &mut [f32]) -> genepi_actor::Result<()> {
            let blind: Vec<DriverState> = states
                .iter()
                .map(|s| DriverState { leaders: [None; LEADERS], zone_speeds: [None; ZONES], ..*s })
                .collect();
            self.0.act(&blind, agents, out)
        }
    }

    #[test]
    fn idm_passes_every_probe_and_case() {
        let base = SegmentConfig::default();
        let r = drive_test(&DriveTestConfig::default(), &base, &mut idm(), true, None).unwrap();
        assert!(r.probes.dangerous > 1000, "{} dangerous probes", r.probes.dangerous);
        assert_eq!(r.probes.braked, r.probes.dangerous, "{:?}", r.probes.unbraked_examples);
        assert_eq!(r.probes.gap_violations + r.probes.leader_speed_violations, 0);
        assert_eq!(r.probes.free_road_right, r.probes.free_road);
        assert_eq!(r.cases.len(), 5);
        for c in &r.cases {
            assert_eq!((c.collisions, c.scripted_collisions), (0, 0), "{}", c.name);
            assert!(c.exited_share > 0.5, "{}: {}", c.name, c.exited_share);
        }
        assert!(r.passed);
    }

    #[test]
    fn bad_drivers_fail() {
        let base = SegmentConfig::default();
        let cfg = DriveTestConfig::default();
        let r = drive_test(&cfg, &base, &mut AlwaysAccelerate, true, None).unwrap();
        assert_eq!(r.probes.braked, 0);
        assert!(!r.probes.passed && !r.passed);
        assert!(r.cases.iter().any(|c| c.collisions > 0), "flooring it crashes somewhere");
        let r = drive_test(&cfg, &base, &mut IgnoresLeader(idm()), true, None).unwrap();
        assert!(r.probes.braked_share < 0.5, "{}", r.probes.braked_share);
        assert!(!r.passed);
        for name in ["stopped_car", "braking_leader", "slow_truck", "stop_and_go"] {
            let c = r.cases.iter().find(|c| c.name == name).unwrap();
            assert!(c.collisions > 0, "a blind driver crashes in {name}");
        }
    }

    #[test]
    fn the_battery_is_deterministic_and_traced() {
        let base = SegmentConfig::default();
        let cfg = DriveTestConfig::default();
        let mut traces = Vec::new();
        let a = drive_test(&cfg, &base, &mut idm(), true, Some(&mut traces)).unwrap();
        let b = drive_test(&cfg, &base, &mut idm(), true, None).unwrap();
        assert_eq!(a, b);
        assert_eq!(traces.len(), 5);
        for (name, t) in &traces {
            assert_eq!(t.samples.iter().any(|s| s.4), name != "dense_entry", "{name}: its scripted vehicle");
        }
        let mut bad = cfg.clone();
        bad.case_seeds.clear();
        assert!(matches!(bad.validate(), Err(Error::Config { field, .. }) if field == "case_seeds"));
    }
}
