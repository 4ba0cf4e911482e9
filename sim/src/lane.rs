//! A lane for traffic-flow measurements (`docs/TRAFFIC.md`): a closed **ring** (every vehicle follows the
//! one ahead, the first follows the last) or an open road behind a scripted **head** vehicle (a platoon).
//!
//! The same drivers as the training road see the same [`DriverState`]s (two leaders, control zones of
//! the driver's observation layout) and move by the same kinematics (the action held for one decision,
//! sub-steps, no reversing, the speed cap), but nothing enters, exits or ends: the population is fixed,
//! which is what the ring's fundamental diagram and the platoon's string stability need. A follower that
//! reaches its leader's rear is counted as a collision and kept touching it at the leader's speed, so that
//! the ring keeps its vehicles.
//!
//! Vehicles are ordered front to back: the leader of vehicle `k` is `k − 1`; on a ring the leader of
//! vehicle 0 is the last one, one lap ahead. Positions are odometers (they never wrap), so gaps need no
//! modular arithmetic; [`LaneVehicle::position`] folds them onto the ring.

use crate::config::{MotivationConfig, PlatoonConfig, RingConfig, RoadConfig, positive};
use crate::error::{Error, Result};
use crate::observation::{DriverState, LEADERS, Layout, Leader, ZONES, zone_speeds};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// A vehicle on a [`Lane`], as a recorder sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LaneVehicle {
    /// Its index, front to back (on a platoon 0 is the head).
    pub index: usize,
    /// Distance driven since the start (front), m.
    pub odometer: f64,
    /// Position of its front on the lane (the odometer folded onto a ring), m.
    pub position: f64,
    /// Speed, m/s.
    pub speed: f32,
    /// Acceleration of the last decision, m/s² (for the head: its profile's mean over the decision).
    pub acceleration: f32,
    /// Bumper-to-bumper gap to its leader, m; `None` for a platoon's head.
    pub gap: Option<f32>,
    /// v*, m/s (the head: its base speed).
    pub desired_speed: f32,
    /// δ (the head: 0).
    pub risk_threshold: f32,
    /// The scripted head of a platoon.
    pub scripted: bool,
}

/// A ring or a platoon, stepped one decision at a time by the drivers' actions.
#[derive(Debug, Clone)]
pub struct Lane {
    road: RoadConfig,
    layout: Layout,
    /// `Some(circumference)` on a ring.
    ring: Option<f64>,
    /// `Some` on a platoon: vehicle 0 follows it.
    head: Option<PlatoonConfig>,
    x: Vec<f64>,
    v: Vec<f32>,
    acc: Vec<f32>,
    desired: Vec<f32>,
    delta: Vec<f32>,
    /// A collision with the leader is in progress (counted once until the gap opens again).
    touching: Vec<bool>,
    /// Driver states of the drivers (every vehicle but a platoon's head), front to back.
    states: Vec<DriverState>,
    noise: Option<(Normal<f32>, ChaCha8Rng)>,
    decision: u64,
    collisions: u64,
}

/// A gap wider than this ends a collision in progress, m.
const CONTACT_CLEARED_M: f32 = 0.5;

fn draw_motivations(
    road: &RoadConfig,
    m: &MotivationConfig,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<f32>, Vec<f32>)> {
    m.validate(n)?;
    let limit = road.speed_limit as f64;
    // Every v* first: populations that differ only in δ get the same desired speeds from one seed.
    let desired = (0..n).map(|i| (limit * m.desired_speed_factor.sample(i, rng)) as f32).collect();
    let delta = (0..n).map(|i| m.risk_threshold.sample(i, rng) as f32).collect();
    Ok((desired, delta))
}

impl Lane {
    /// A ring of `ring.vehicles` drivers with motivations drawn from `motivation` (vehicle by vehicle,
    /// front to back), observed in `layout`, deterministic from `seed`.
    pub fn ring(
        road: &RoadConfig,
        layout: Layout,
        motivation: &MotivationConfig,
        ring: &RingConfig,
        seed: u64,
    ) -> Result<Lane> {
        road.validate()?;
        positive("ring.length_m", ring.length_m)?;
        positive("ring.initial_headway_s", ring.initial_headway_s)?;
        let n = ring.vehicles;
        if n < 3 {
            return Err(Error::config("ring.vehicles", format!("{n}: a ring needs at least 3 vehicles")));
        }
        let (len, circumference) = (road.vehicle_length_m as f64, ring.length_m as f64);
        let spacing = circumference / n as f64;
        if spacing <= len {
            return Err(Error::config(
                "ring.vehicles",
                format!("{n} vehicles of {len} m do not fit on {circumference} m"),
            ));
        }
        let gap = spacing - len;
        if !(ring.jitter_m.is_finite() && ring.jitter_m >= 0.0 && ring.jitter_m as f64 <= gap / 4.0) {
            return Err(Error::config(
                "ring.jitter_m",
                format!("{} must lie in [0, {:.3}] (a quarter of the even gap)", ring.jitter_m, gap / 4.0),
            ));
        }
        if !(ring.noise_m_s2.is_finite() && ring.noise_m_s2 >= 0.0) {
            return Err(Error::config("ring.noise_m_s2", format!("{} must be ≥ 0", ring.noise_m_s2)));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (desired, delta) = draw_motivations(road, motivation, n, &mut rng)?;
        // Start positions from a stream of their own: the same for every population of one seed.
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x9051_7EED_0000_0003);
        let x: Vec<f64> = (0..n)
            .map(|k| {
                let even = (n - 1 - k) as f64 * spacing;
                even + ring.jitter_m as f64 * (2.0 * rng.random::<f64>() - 1.0)
            })
            .collect();
        let v0 = ((gap / ring.initial_headway_s as f64) as f32).min(0.7 * road.speed_limit);
        let noise = (ring.noise_m_s2 > 0.0).then(|| {
            let normal = Normal::new(0.0, ring.noise_m_s2).expect("a finite positive deviation");
            (normal, ChaCha8Rng::seed_from_u64(seed ^ 0x0153_7EED_0000_0002))
        });
        Ok(Lane::build(road, layout, Some(circumference), None, x, vec![v0; n], desired, delta, noise))
    }

    /// A platoon: the scripted head (vehicle 0) and `platoon.followers` drivers behind it, each
    /// `initial_gap_m` behind its leader at the base speed.
    pub fn platoon(
        road: &RoadConfig,
        layout: Layout,
        motivation: &MotivationConfig,
        platoon: &PlatoonConfig,
        seed: u64,
    ) -> Result<Lane> {
        road.validate()?;
        if platoon.followers == 0 {
            return Err(Error::config("platoon.followers", "must be at least 1"));
        }
        positive("platoon.base_speed", platoon.base_speed)?;
        if platoon.base_speed > road.max_speed {
            return Err(Error::config(
                "platoon.base_speed",
                format!("{} is above the road's speed cap {}", platoon.base_speed, road.max_speed),
            ));
        }
        positive("platoon.initial_gap_m", platoon.initial_gap_m)?;
        if let Some(d) = &platoon.disturbance {
            if !(d.amplitude.is_finite() && d.amplitude >= 0.0 && d.amplitude <= platoon.base_speed) {
                return Err(Error::config(
                    "platoon.disturbance.amplitude",
                    format!("{} must lie in [0, base_speed = {}]", d.amplitude, platoon.base_speed),
                ));
            }
            positive("platoon.disturbance.frequency_hz", d.frequency_hz)?;
            positive("platoon.disturbance.periods", d.periods)?;
            if !(d.start_s.is_finite() && d.start_s >= 0.0) {
                return Err(Error::config("platoon.disturbance.start_s", format!("{} must be ≥ 0", d.start_s)));
            }
        }
        let n = platoon.followers + 1;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (mut desired, mut delta) = draw_motivations(road, motivation, platoon.followers, &mut rng)?;
        desired.insert(0, platoon.base_speed);
        delta.insert(0, 0.0);
        let step = (platoon.initial_gap_m + road.vehicle_length_m) as f64;
        let x: Vec<f64> = (0..n).map(|k| (n - 1 - k) as f64 * step).collect();
        let v = vec![platoon.base_speed; n];
        Ok(Lane::build(road, layout, None, Some(platoon.clone()), x, v, desired, delta, None))
    }

    #[allow(clippy::too_many_arguments)]
    fn build(
        road: &RoadConfig,
        layout: Layout,
        ring: Option<f64>,
        head: Option<PlatoonConfig>,
        x: Vec<f64>,
        v: Vec<f32>,
        desired: Vec<f32>,
        delta: Vec<f32>,
        noise: Option<(Normal<f32>, ChaCha8Rng)>,
    ) -> Lane {
        let n = x.len();
        let drivers = if head.is_some() { n - 1 } else { n };
        let empty = DriverState {
            speed: 0.0,
            desired_speed: 1.0,
            risk_threshold: 1.0,
            zone_speeds: [None; ZONES],
            leaders: [None; LEADERS],
            speed_limit: road.speed_limit,
        };
        let mut lane = Lane {
            road: road.clone(),
            layout,
            ring,
            head,
            x,
            v,
            acc: vec![0.0; n],
            desired,
            delta,
            touching: vec![false; n],
            states: vec![empty; drivers],
            noise,
            decision: 0,
            collisions: 0,
        };
        lane.refresh();
        lane
    }

    /// Vehicles, the head included.
    pub fn len(&self) -> usize {
        self.x.len()
    }

    /// Whether it holds no vehicle (never: a lane has at least one driver).
    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    /// The drivers' states, front to back (on a platoon vehicle `k + 1`'s is entry `k`): one action each.
    pub fn states(&self) -> &[DriverState] {
        &self.states
    }

    /// Index of the first driver (1 on a platoon, behind its head).
    pub fn first_driver(&self) -> usize {
        self.head.is_some() as usize
    }

    /// The ring's circumference, m; `None` on a platoon.
    pub fn ring_length(&self) -> Option<f64> {
        self.ring
    }

    /// Seconds since the start.
    pub fn time_s(&self) -> f64 {
        self.decision as f64 * self.road.decision_interval_s as f64
    }

    /// Collisions so far (a follower reaching its leader's rear; one lasting contact counts once).
    pub fn collisions(&self) -> u64 {
        self.collisions
    }

    /// The road's geometry and kinematics.
    pub fn road(&self) -> &RoadConfig {
        &self.road
    }

    /// Every vehicle, front to back.
    pub fn vehicles(&self) -> impl Iterator<Item = LaneVehicle> + '_ {
        (0..self.len()).map(|k| LaneVehicle {
            index: k,
            odometer: self.x[k],
            position: self.ring.map_or(self.x[k], |c| self.x[k].rem_euclid(c)),
            speed: self.v[k],
            acceleration: self.acc[k],
            gap: self.gap(k).map(|g| g as f32),
            desired_speed: self.desired[k],
            risk_threshold: self.delta[k],
            scripted: k == 0 && self.head.is_some(),
        })
    }

    /// Vehicle `k`'s leader and the distance from `k`'s front to the leader's front (one lap added on a
    /// ring when the leader is the last vehicle).
    #[inline]
    fn leader_of(&self, k: usize) -> Option<(usize, f64)> {
        if k > 0 {
            return Some((k - 1, self.x[k - 1]));
        }
        let c = self.ring?;
        let last = self.len() - 1;
        Some((last, self.x[last] + c))
    }

    #[inline]
    fn gap(&self, k: usize) -> Option<f64> {
        self.leader_of(k).map(|(_, front)| front - self.road.vehicle_length_m as f64 - self.x[k])
    }

    /// Applies one action `u ∈ [−1, 1]` per driver (front to back, as [`Lane::states`]) for one decision
    /// interval. Actions outside [−1, 1] are clamped; a NaN action is refused before anything moves.
    pub fn step(&mut self, actions: &[f32]) -> Result<()> {
        let first = self.first_driver();
        if actions.len() != self.states.len() {
            return Err(Error::ActionCount { expected: self.states.len(), got: actions.len() });
        }
        if let Some(k) = actions.iter().position(|u| u.is_nan()) {
            return Err(Error::NanAction { vehicle: k + first });
        }
        let max_a = self.road.max_acceleration;
        for (k, &u) in actions.iter().enumerate() {
            let mut a = u.clamp(-1.0, 1.0) * max_a;
            if let Some((normal, rng)) = &mut self.noise {
                a = (a + normal.sample(rng)).clamp(-max_a, max_a);
            }
            self.acc[k + first] = a;
        }
        let dt = (self.road.decision_interval_s / self.road.substeps as f32) as f64;
        let t0 = self.time_s();
        let v_max = self.road.max_speed;
        for sub in 0..self.road.substeps {
            for k in first..self.len() {
                let (a, v0) = (self.acc[k] as f64, self.v[k] as f64);
                let v1 = v0 + a * dt;
                if v1 < 0.0 {
                    self.x[k] += v0 * v0 / (-2.0 * a);
                    self.v[k] = 0.0;
                } else {
                    self.x[k] += v0 * dt + 0.5 * a * dt * dt;
                    self.v[k] = (v1 as f32).min(v_max);
                }
            }
            if let Some(p) = &self.head {
                let v1 = p.head_speed(t0 + (sub + 1) as f64 * dt);
                self.x[0] += 0.5 * (self.v[0] + v1) as f64 * dt;
                self.v[0] = v1;
            }
            self.resolve_contacts();
        }
        if let Some(p) = &self.head {
            let dt = self.road.decision_interval_s as f64;
            self.acc[0] = ((p.head_speed(t0 + dt) - p.head_speed(t0)) as f64 / dt) as f32;
        }
        self.decision += 1;
        self.refresh();
        Ok(())
    }

    /// Keeps every follower behind its leader: one that reached the leader's rear touches it at no more
    /// than the leader's speed, and counts as a collision if it was not touching already.
    fn resolve_contacts(&mut self) {
        let len = self.road.vehicle_length_m as f64;
        let order = (1..self.len()).chain(self.ring.map(|_| 0));
        for k in order {
            let Some((l, front)) = self.leader_of(k) else { continue };
            let gap = front - len - self.x[k];
            if gap < 0.0 {
                if !self.touching[k] {
                    self.collisions += 1;
                    self.touching[k] = true;
                }
                self.x[k] = front - len;
                self.v[k] = self.v[k].min(self.v[l]);
            } else if gap > CONTACT_CLEARED_M as f64 {
                self.touching[k] = false;
            }
        }
    }

    /// Rebuilds every driver's state.
    fn refresh(&mut self) {
        let first = self.first_driver();
        for k in first..self.len() {
            self.states[k - first] = self.build_state(k);
        }
    }

    fn build_state(&self, k: usize) -> DriverState {
        let len = self.road.vehicle_length_m as f64;
        // The vehicles ahead, nearest first: (vehicle, distance from k's front to its front); never k
        // itself (on a ring the chain stops one vehicle short of a lap).
        let others = if self.ring.is_some() { self.len() - 1 } else { k };
        let chain = || {
            let (mut j, mut rel) = (k, 0.0f64);
            std::iter::from_fn(move || {
                let (l, front) = self.leader_of(j)?;
                rel += front - self.x[j];
                j = l;
                Some((l, rel))
            })
            .take(others)
        };
        let mut leaders = [None; LEADERS];
        let mut behind = 0.0;
        for (m, (l, rel)) in chain().take(LEADERS).enumerate() {
            leaders[m] = Some(Leader { gap: (rel - len - behind) as f32, speed: self.v[l] });
            behind = rel;
        }
        let ahead = chain().map(|(l, rel)| ((rel - len) as f32, self.v[l]));
        let zone_speeds = zone_speeds(self.layout, self.road.zone_geometry(), self.v[k], ahead);
        DriverState {
            speed: self.v[k],
            desired_speed: self.desired[k],
            risk_threshold: self.delta[k],
            zone_speeds,
            leaders,
            speed_limit: self.road.speed_limit,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Disturbance;
    use crate::dist::Dist;
    use crate::idm::Idm;

    fn idm_actions(lane: &Lane, idm: &Idm) -> Vec<f32> {
        lane.states().iter().map(|s| idm.action(s, lane.road().max_acceleration)).collect()
    }

    fn ring(vehicles: usize, length_m: f32, noise: f32) -> RingConfig {
        RingConfig { length_m, vehicles, jitter_m: 1.0, noise_m_s2: noise, ..RingConfig::default() }
    }

    #[test]
    fn a_ring_keeps_its_vehicles_and_its_length() {
        let road = RoadConfig::default();
        let (idm, len) = (Idm::default(), road.vehicle_length_m as f64);
        let mut lane =
            Lane::ring(&road, Layout::DEFAULT, &MotivationConfig::default(), &ring(22, 230.0, 0.3), 7).unwrap();
        for _ in 0..600 {
            let a = idm_actions(&lane, &idm);
            lane.step(&a).unwrap();
            let vs: Vec<LaneVehicle> = lane.vehicles().collect();
            assert_eq!(vs.len(), 22);
            // Gaps and vehicles add up to the circumference: nobody is lost, nobody overlaps.
            let total: f64 = vs.iter().map(|v| v.gap.unwrap() as f64 + len).sum();
            assert!((total - 230.0).abs() < 1e-3, "{total}");
            assert!(vs.iter().all(|v| v.gap.unwrap() >= -1e-4 && (0.0..230.0).contains(&v.position)));
            // Every driver sees its two leaders, the first one the last vehicle a lap ahead.
            let s0 = lane.states()[0];
            assert!((s0.leaders[0].unwrap().gap - vs[0].gap.unwrap()).abs() < 1e-4);
            assert_eq!(s0.leaders[0].unwrap().speed, vs[21].speed);
            assert_eq!(s0.leaders[1].unwrap().speed, vs[20].speed);
        }
        assert!(lane.time_s() > 299.0);
    }

    #[test]
    fn a_ring_is_deterministic_for_a_seed() {
        let road = RoadConfig::default();
        let run = |seed| {
            let mut lane =
                Lane::ring(&road, Layout::DEFAULT, &MotivationConfig::default(), &ring(30, 1000.0, 0.2), seed).unwrap();
            for _ in 0..200 {
                let a = idm_actions(&lane, &Idm::default());
                lane.step(&a).unwrap();
            }
            lane.vehicles().map(|v| (v.odometer, v.speed, v.desired_speed, v.risk_threshold)).collect::<Vec<_>>()
        };
        assert_eq!(run(3), run(3));
        assert_ne!(run(3), run(4));
    }

    #[test]
    fn a_platoons_head_follows_its_profile() {
        let road = RoadConfig::default();
        let p = PlatoonConfig {
            followers: 5,
            base_speed: 20.0,
            initial_gap_m: 35.0,
            disturbance: Some(Disturbance { amplitude: 4.0, frequency_hz: 0.1, periods: 2.0, start_s: 10.0 }),
        };
        let mut lane = Lane::platoon(&road, Layout::DEFAULT, &MotivationConfig::default(), &p, 1).unwrap();
        assert_eq!((lane.len(), lane.states().len(), lane.first_driver()), (6, 5, 1));
        let mut lowest = f32::MAX;
        for _ in 0..100 {
            let a = idm_actions(&lane, &Idm::default());
            lane.step(&a).unwrap();
            let head = lane.vehicles().next().unwrap();
            assert!(head.scripted && head.gap.is_none());
            assert!((head.speed - p.head_speed(lane.time_s())).abs() < 1e-5);
            lowest = lowest.min(head.speed);
        }
        // It started 5 × 40 m ahead and drove 50 s at 20 m/s: the two periods' dips cancel out.
        let odometer = lane.vehicles().next().unwrap().odometer;
        assert!((lowest - 16.0).abs() < 0.05, "{lowest}");
        assert!((odometer - (5.0 * 40.0 + 50.0 * 20.0)).abs() < 0.5, "{odometer}");
        assert_eq!(p.head_speed(5.0), 20.0);
        assert!((p.head_speed(12.5) - 16.0).abs() < 1e-4);
        assert_eq!(p.head_speed(31.0), 20.0);
    }

    #[test]
    fn collisions_are_counted_and_the_follower_stays_behind() {
        let road = RoadConfig::default();
        let p = PlatoonConfig { followers: 1, base_speed: 10.0, initial_gap_m: 5.0, disturbance: None };
        let mut lane = Lane::platoon(&road, Layout::DEFAULT, &MotivationConfig::default(), &p, 1).unwrap();
        for _ in 0..10 {
            lane.step(&[1.0]).unwrap();
        }
        assert_eq!(lane.collisions(), 1);
        let follower = lane.vehicles().nth(1).unwrap();
        assert!(follower.gap.unwrap().abs() < 1e-6 && follower.speed <= 10.0 + 1e-5);
    }

    #[test]
    fn bad_lanes_and_actions_name_their_field() {
        let road = RoadConfig::default();
        let m = MotivationConfig::default();
        let field = |r: Result<Lane>| match r {
            Err(Error::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        };
        assert_eq!(field(Lane::ring(&road, Layout::DEFAULT, &m, &ring(2, 100.0, 0.0), 1)), "ring.vehicles");
        assert_eq!(field(Lane::ring(&road, Layout::DEFAULT, &m, &ring(30, 100.0, 0.0), 1)), "ring.vehicles");
        let jitter = RingConfig { jitter_m: 30.0, ..RingConfig::default() };
        assert_eq!(field(Lane::ring(&road, Layout::DEFAULT, &m, &jitter, 1)), "ring.jitter_m");
        let bad_m = MotivationConfig { risk_threshold: Dist::fixed(-1.0), ..MotivationConfig::default() };
        assert_eq!(
            field(Lane::ring(&road, Layout::DEFAULT, &bad_m, &RingConfig::default(), 1)),
            "motivation.risk_threshold"
        );
        let p = PlatoonConfig {
            disturbance: Some(Disturbance { frequency_hz: 0.0, ..Disturbance::default() }),
            ..PlatoonConfig::default()
        };
        assert_eq!(field(Lane::platoon(&road, Layout::DEFAULT, &m, &p, 1)), "platoon.disturbance.frequency_hz");
        let mut lane = Lane::platoon(&road, Layout::DEFAULT, &m, &PlatoonConfig::default(), 1).unwrap();
        assert_eq!(lane.step(&[0.0]), Err(Error::ActionCount { expected: 10, got: 1 }));
        let mut a = vec![0.0; 10];
        a[3] = f32::NAN;
        assert_eq!(lane.step(&a), Err(Error::NanAction { vehicle: 4 }));
    }
}
