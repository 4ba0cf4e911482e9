//! The state probes: a grid of driver states built physically, each answered by the driver, judged for
//! braking when closing fast, monotonicity in the gap and the leader's speed, and the free road.

use super::DriveTestConfig;
use crate::error::Result;
use genepi_actor::Driver;
use genepi_sim::{DriverState, LEADERS, Layout, Leader, RoadConfig, risk, zone_speeds};
use serde::{Deserialize, Serialize};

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
        let problem = format!("answered {} to probe {k}", u[k]);
        return Err(genepi_actor::Error::Driver { driver: driver.name(), problem }.into());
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

#[cfg(test)]
mod tests {
    use super::*;
    use genepi_sim::ZONES;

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
