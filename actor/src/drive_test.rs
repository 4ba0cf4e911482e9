//! The driving test (docs/ROAD.md, "Qualified"): a fixed, seeded battery that any [`Driver`] takes, with a
//! verdict per case.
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

use crate::decision::rollout;
use crate::driver::Driver;
use crate::error::{Error, Result};
use genepi_sim::events::EventsConfig;
use genepi_sim::{Dist, DriverState, LEADERS, Layout, Leader, RoadConfig, Segment, SegmentConfig, risk, zone_speeds};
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

/// One probe state that a driver answered wrongly (for the report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeExample {
    /// Own speed, m/s.
    pub speed: f32,
    /// Gap to leader 1, m (`None`: free road).
    pub gap: Option<f32>,
    /// Leader 1 speed, m/s.
    pub leader_speed: Option<f32>,
    /// δ.
    pub risk_threshold: f32,
    /// v*, m/s.
    pub desired_speed: f32,
    /// The answer, m/s².
    pub acceleration: f32,
}

/// The state probes' verdict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProbeReport {
    /// Probe states asked, free road included.
    pub states: usize,
    /// Closing states with ER > 2δ.
    pub dangerous: usize,
    /// Of those, answered by braking.
    pub braked: usize,
    /// `braked / dangerous`.
    pub braked_share: f32,
    /// Neighbouring pairs compared along the gap axis.
    pub gap_pairs: usize,
    /// Pairs where the shorter gap gave a higher acceleration (beyond the tolerance).
    pub gap_violations: usize,
    /// Neighbouring pairs compared along the leader-speed axis.
    pub leader_speed_pairs: usize,
    /// Pairs where the slower leader gave a higher acceleration (beyond the tolerance).
    pub leader_speed_violations: usize,
    /// Violations over pairs, both axes.
    pub violation_share: f32,
    /// Free-road probes judged (away from v* by more than the margin).
    pub free_road: usize,
    /// Of those, answered in the right direction.
    pub free_road_right: usize,
    /// `free_road_right / free_road`.
    pub free_road_share: f32,
    /// Up to 10 dangerous probes answered without braking, worst (highest acceleration) first.
    pub unbraked_examples: Vec<ProbeExample>,
    /// Up to 10 monotonicity violations as `[shorter gap or slower leader, the neighbour]`, largest first.
    pub violation_examples: Vec<[ProbeExample; 2]>,
    /// All three bars met.
    pub passed: bool,
}

/// One closed-loop case's verdict over its seeds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseReport {
    /// The case.
    pub name: String,
    /// Why a driver that keeps to its own δ can always avoid a collision here.
    pub why: String,
    /// Episodes (one per seed).
    pub episodes: usize,
    /// Collisions in which an agent crashed into the vehicle ahead.
    pub collisions: u32,
    /// Collisions of scripted vehicles (into an agent that braked without need, for example).
    pub scripted_collisions: u32,
    /// Smallest time to collision of any agent, s.
    pub min_ttc_s: Option<f32>,
    /// Share of agent decisions with ER > δ.
    pub share_over_risk: f32,
    /// Mean |v − v*| over agent decisions, m/s.
    pub mean_abs_speed_error: f32,
    /// Share of agents that finished their trip.
    pub exited_share: f32,
    /// No collision of any kind.
    pub passed: bool,
}

/// A recorded closed-loop episode (first seed of a case), for figures.
#[derive(Debug, Clone, Default)]
pub struct CaseTrace {
    /// `(t s, slot, x m, v m/s, scripted)` of every vehicle at every decision.
    pub samples: Vec<(f32, u32, f32, f32, bool)>,
    /// Road length, m.
    pub length_m: f32,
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

/// A closed-loop case: a road and the reason a collision on it is the driver's fault.
#[derive(Debug, Clone)]
pub struct Case {
    /// Its name.
    pub name: &'static str,
    /// Why a careful driver always avoids the collision.
    pub why: &'static str,
    /// The road.
    pub config: SegmentConfig,
}

/// The five closed-loop cases on `base`'s road and motivations (its own events replaced), `agents`
/// learning agents each.
pub fn cases(base: &SegmentConfig, agents: usize) -> Vec<Case> {
    let mut plain = base.clone();
    plain.traffic.vehicles = agents;
    plain.traffic.events = EventsConfig::off();
    let first = Dist::fixed(0.0);
    let mut stopped = plain.clone();
    let s = &mut stopped.traffic.events.stopped_vehicle;
    (s.probability, s.count) = (1.0, 1);
    s.position_m = Dist::uniform(600.0, 1400.0);
    s.appear_at_s = Dist::uniform(5.0, 25.0);
    s.duration_s = Dist::fixed(20.0);
    s.stopping_deceleration = 4.0;
    let mut braking = plain.clone();
    let h = &mut braking.traffic.events.hard_braking;
    (h.probability, h.count, h.queue_position) = (1.0, 1, first.clone());
    h.cruise_speed = Dist::fixed(33.0);
    h.brake_after_s = Dist::uniform(15.0, 30.0);
    h.deceleration = Dist::uniform(2.0, 3.0);
    h.duration_s = Dist::fixed(20.0);
    h.hold_s = Dist::uniform(3.0, 10.0);
    h.resume_acceleration = Dist::fixed(1.5);
    let mut truck = plain.clone();
    let w = &mut truck.traffic.events.slow_vehicle;
    (w.probability, w.count, w.queue_position) = (1.0, 1, first.clone());
    w.speed = Dist::uniform(15.0, 20.0);
    let mut wave = plain.clone();
    let g = &mut wave.traffic.events.stop_and_go;
    (g.probability, g.count, g.queue_position) = (1.0, 1, first);
    g.high_speed = Dist::uniform(25.0, 30.0);
    g.low_speed = Dist::uniform(0.0, 5.0);
    g.high_s = Dist::uniform(5.0, 10.0);
    g.low_s = Dist::uniform(2.0, 6.0);
    g.deceleration = Dist::uniform(1.5, 3.0);
    g.acceleration = Dist::uniform(1.0, 2.0);
    let mut dense = plain;
    let d = &mut dense.traffic.events.dense_entry;
    d.probability = 1.0;
    d.entry_headway_s = Dist::fixed(1.0);
    d.initial_speed = Dist::uniform(25.0, 33.0);
    vec![
        Case {
            name: "stopped_car",
            why: "the stopped car appears only where the vehicle behind it can stop braking at 4 m/s² after one \
                  0.5 s decision of reaction; every agent can brake at 5 m/s², and one that keeps its ER \
                  ≤ δ sees the car (ER = 5v/s) long before it must brake fully",
            config: stopped,
        },
        Case {
            name: "braking_leader",
            why: "the leader brakes from 33 m/s to a stop at 2–3 m/s², below the follower's 5 m/s²: braking as \
                  hard as the vehicle ahead, one decision late, needs only the gap covered in that 0.5 s, which \
                  ER ≤ δ ≤ 2 keeps (ithw ≤ δ means a headway of at least 1/δ ≥ 0.5 s)",
            config: braking,
        },
        Case {
            name: "slow_truck",
            why: "the truck keeps 15–20 m/s and never brakes; entry at ER < 1 puts a follower at least \
                  5v − 4v_truck behind it, more than the 0.5·Δv + Δv²/10 m it needs to match the truck's speed \
                  at 5 m/s²",
            config: truck,
        },
        Case {
            name: "stop_and_go",
            why: "the wave leader slows to 0–5 m/s at 1.5–3 m/s², below the 5 m/s² a follower can brake, so \
                  (as for the braking leader) a follower keeping ER ≤ δ stops behind it, and every agent \
                  further back faces a vehicle that brakes no harder than it needed to",
            config: wave,
        },
        Case {
            name: "dense_entry",
            why: "agents enter at 1 s headways and 25–33 m/s, admitted only where they could match their \
                  leader's speed braking at 4 m/s² after one decision, and nobody brakes on purpose: keeping or \
                  opening the entry gap avoids every collision",
            config: dense,
        },
    ]
}

/// A probe state built physically on `road`, observed in `layout`: zone speeds come from where the leaders'
/// rears are, as the simulator builds them ([`genepi_sim::zone_speeds`]; layout 3 leaves the leaders out).
pub fn probe_state(
    road: &RoadConfig,
    layout: Layout,
    speed: f32,
    desired_speed: f32,
    risk_threshold: f32,
    leader: Option<Leader>,
    second: Option<Leader>,
) -> DriverState {
    let mut leaders = [None; LEADERS];
    let mut rears = Vec::with_capacity(LEADERS);
    if let Some(l1) = leader {
        leaders[0] = Some(l1);
        rears.push((l1.gap, l1.speed));
        if let Some(l2) = second {
            leaders[1] = Some(l2);
            rears.push((l1.gap + road.vehicle_length_m + l2.gap, l2.speed));
        }
    }
    let zone_speeds = zone_speeds(layout, road.zone_geometry(), speed, rears);
    DriverState { speed, desired_speed, risk_threshold, zone_speeds, leaders, speed_limit: road.speed_limit }
}

/// The state probes on `road`, zones built for `layout`.
pub fn probes(
    cfg: &DriveTestConfig,
    road: &RoadConfig,
    layout: Layout,
    driver: &mut dyn Driver,
) -> Result<ProbeReport> {
    let max_a = road.max_acceleration;
    let (ns, ng, nl) = (cfg.speeds.len(), cfg.gaps.len(), cfg.leader_speeds.len());
    let mut gaps = cfg.gaps.clone();
    gaps.sort_by(f32::total_cmp);
    let mut leader_speeds = cfg.leader_speeds.clone();
    leader_speeds.sort_by(f32::total_cmp);
    let seconds: Vec<Option<Leader>> = std::iter::once(None)
        .chain(cfg.second_leaders.iter().map(|&[gap, speed]| Some(Leader { gap, speed })))
        .collect();
    // Grid order: (desired, δ, second, speed, leader speed, gap) with gap fastest.
    let mut states = Vec::new();
    for &f in &cfg.desired_speed_factors {
        for &delta in &cfg.risk_thresholds {
            for &second in &seconds {
                for &v in &cfg.speeds {
                    for &vl in &leader_speeds {
                        for &g in &gaps {
                            let leader = Some(Leader { gap: g, speed: vl });
                            states.push(probe_state(road, layout, v, f * road.speed_limit, delta, leader, second));
                        }
                    }
                }
            }
        }
    }
    let with_leader = states.len();
    for &f in &cfg.desired_speed_factors {
        for &delta in &cfg.risk_thresholds {
            for &v in &cfg.speeds {
                states.push(probe_state(road, layout, v, f * road.speed_limit, delta, None, None));
            }
        }
    }
    let agents = vec![0u32; states.len()];
    let mut u = vec![0.0f32; states.len()];
    driver.act(&states, &agents, &mut u)?;
    let acc: Vec<f32> = u.iter().map(|&x| x.clamp(-1.0, 1.0) * max_a).collect();
    if let Some(k) = acc.iter().position(|a| !a.is_finite()) {
        return Err(Error::Driver { driver: driver.name(), problem: format!("answered {} to probe {k}", u[k]) });
    }

    let (mut dangerous, mut braked) = (0, 0);
    let mut unbraked = Vec::new();
    for (s, &a) in states[..with_leader].iter().zip(&acc) {
        let l = s.leaders[0].expect("a leader");
        let r = risk(s.speed, l);
        if s.speed > l.speed && r.evaluated > 2.0 * s.risk_threshold {
            dangerous += 1;
            if a < cfg.brake_below_mps2 {
                braked += 1;
            } else {
                unbraked.push(ProbeExample {
                    speed: s.speed,
                    gap: Some(l.gap),
                    leader_speed: Some(l.speed),
                    risk_threshold: s.risk_threshold,
                    desired_speed: s.desired_speed,
                    acceleration: a,
                });
            }
        }
    }
    unbraked.sort_by(|a, b| b.acceleration.total_cmp(&a.acceleration));
    unbraked.truncate(10);

    let tol = cfg.monotonicity_tolerance_mps2;
    let blocks = with_leader / (ns * nl * ng);
    let (mut gap_pairs, mut gap_violations, mut lead_pairs, mut lead_violations) = (0, 0, 0, 0);
    let mut violations: Vec<(f32, usize, usize)> = Vec::new();
    let example = |k: usize| {
        let s = &states[k];
        ProbeExample {
            speed: s.speed,
            gap: s.leaders[0].map(|l| l.gap),
            leader_speed: s.leaders[0].map(|l| l.speed),
            risk_threshold: s.risk_threshold,
            desired_speed: s.desired_speed,
            acceleration: acc[k],
        }
    };
    for b in 0..blocks * ns {
        let base = b * nl * ng;
        let idx = |l: usize, g: usize| base + l * ng + g;
        for l in 0..nl {
            for g in 1..ng {
                gap_pairs += 1;
                let (lo, hi) = (idx(l, g - 1), idx(l, g));
                if acc[lo] > acc[hi] + tol {
                    gap_violations += 1;
                    violations.push((acc[lo] - acc[hi], lo, hi));
                }
            }
        }
        for g in 0..ng {
            for l in 1..nl {
                lead_pairs += 1;
                let (lo, hi) = (idx(l - 1, g), idx(l, g));
                if acc[lo] > acc[hi] + tol {
                    lead_violations += 1;
                    violations.push((acc[lo] - acc[hi], lo, hi));
                }
            }
        }
    }
    violations.sort_by(|a, b| b.0.total_cmp(&a.0));
    let violation_examples = violations.iter().take(10).map(|&(_, lo, hi)| [example(lo), example(hi)]).collect();
    let (mut free_road, mut free_road_right) = (0, 0);
    for (s, &a) in states[with_leader..].iter().zip(&acc[with_leader..]) {
        if s.speed < s.desired_speed - cfg.free_road_margin_mps {
            free_road += 1;
            free_road_right += (a > 0.0) as usize;
        } else if s.speed > s.desired_speed + cfg.free_road_margin_mps {
            free_road += 1;
            free_road_right += (a < 0.0) as usize;
        }
    }
    let share = |a: usize, b: usize, empty: f32| if b == 0 { empty } else { a as f32 / b as f32 };
    let braked_share = share(braked, dangerous, 1.0);
    let violation_share = share(gap_violations + lead_violations, gap_pairs + lead_pairs, 0.0);
    let free_road_share = share(free_road_right, free_road, 1.0);
    Ok(ProbeReport {
        states: states.len(),
        dangerous,
        braked,
        braked_share,
        gap_pairs,
        gap_violations,
        leader_speed_pairs: lead_pairs,
        leader_speed_violations: lead_violations,
        violation_share,
        free_road,
        free_road_right,
        free_road_share,
        unbraked_examples: unbraked,
        violation_examples,
        passed: braked_share >= cfg.min_braked_share
            && violation_share <= cfg.max_violation_share
            && free_road_share >= cfg.min_free_road_share,
    })
}

/// Runs one closed-loop case over every seed (all seeds' segments in one batched rollout); records the
/// first seed's episode when `trace` is given.
pub fn run_case(
    cfg: &DriveTestConfig,
    case: &Case,
    driver: &mut dyn Driver,
    mut trace: Option<&mut CaseTrace>,
) -> Result<CaseReport> {
    let mut segs =
        cfg.case_seeds.iter().map(|&s| Segment::new(case.config.clone(), s)).collect::<Result<Vec<_>, _>>()?;
    let offsets = vec![0u32; segs.len()];
    if let Some(t) = trace.as_deref_mut() {
        t.length_m = case.config.road.length_m;
        t.samples.extend(vehicle_samples(&segs[0]));
    }
    let episodes = rollout(&mut segs, &offsets, driver, |s, seg| {
        if s == 0
            && let Some(t) = trace.as_deref_mut()
        {
            t.samples.extend(vehicle_samples(seg));
        }
    })?;
    let agents: Vec<_> = episodes.iter().flat_map(|e| &e.agents).filter(|a| a.entered).collect();
    let decisions: f32 = agents.iter().map(|a| a.decisions as f32).sum::<f32>().max(1.0);
    let collisions = episodes.iter().map(|e| e.segment.collisions).sum();
    let scripted_collisions = episodes.iter().map(|e| e.segment.scripted_collisions).sum();
    Ok(CaseReport {
        name: case.name.into(),
        why: case.why.into(),
        episodes: episodes.len(),
        collisions,
        scripted_collisions,
        min_ttc_s: agents.iter().filter_map(|a| a.min_ttc_s).reduce(f32::min),
        share_over_risk: agents.iter().map(|a| a.share_over_risk * a.decisions as f32).sum::<f32>() / decisions,
        mean_abs_speed_error: agents.iter().map(|a| a.mean_abs_speed_error * a.decisions as f32).sum::<f32>()
            / decisions,
        exited_share: agents.iter().filter(|a| a.exited).count() as f32 / agents.len().max(1) as f32,
        passed: collisions == 0 && scripted_collisions == 0,
    })
}

fn vehicle_samples(seg: &Segment) -> impl Iterator<Item = (f32, u32, f32, f32, bool)> + '_ {
    let t = seg.time_s();
    seg.vehicles().map(move |v| (t, v.agent, v.x, v.speed, v.scripted.is_some()))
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
    use crate::driver::IdmDriver;
    use genepi_sim::{Idm, ZONES};

    fn idm() -> IdmDriver {
        IdmDriver { idm: Idm::default(), max_acceleration: 5.0 }
    }

    /// Floors it whatever happens.
    struct AlwaysAccelerate;
    impl Driver for AlwaysAccelerate {
        fn name(&self) -> String {
            "always-accelerate".into()
        }
        fn act(&mut self, _: &[DriverState], _: &[u32], out: &mut [f32]) -> Result<()> {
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
        fn act(&mut self, states: &[DriverState], agents: &[u32], out: &mut [f32]) -> Result<()> {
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

    #[test]
    fn probe_zones_follow_the_leaders() {
        let road = RoadConfig::default();
        // 20 m/s: zones 30 m wide; leader 1's rear 10 m ahead (zone 1), leader 2's rear 10 + 5 + 50 m.
        let s = probe_state(
            &road,
            Layout::PaperFloor,
            20.0,
            36.0,
            1.5,
            Some(Leader { gap: 10.0, speed: 15.0 }),
            Some(Leader { gap: 50.0, speed: 25.0 }),
        );
        assert_eq!(s.zone_speeds, [Some(15.0), None, Some(25.0), None]);
        let free = probe_state(&road, Layout::PaperFloor, 20.0, 36.0, 1.5, None, None);
        assert_eq!(free.zone_speeds, [None; ZONES]);
        // Layout 3 leaves both leaders out of the zones.
        let l = Some(Leader { gap: 10.0, speed: 15.0 });
        assert_eq!(probe_state(&road, Layout::Monotone, 20.0, 36.0, 1.5, l, l).zone_speeds, [None; ZONES]);
    }
}
