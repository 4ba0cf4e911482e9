//! Human-likeness: the distributions of time headway, acceleration and jerk of a population in mixed
//! traffic on the training road (its training events included), beside ranges reported for real traffic.

use crate::error::Result;
use crate::stats::{Quantiles, histogram, share};
use genepi_actor::{Driver, rollout};
use genepi_sim::{Scenario, Segment, SegmentConfig};
use serde::{Deserialize, Serialize};

/// How the distributions are sampled.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HumanConfig {
    /// The scenario driven (`default`: the training road with its events; `paper`: without them).
    pub scenario: Scenario,
    /// Agents per episode.
    pub agents: usize,
    /// Episodes (seeds `seed`, `seed + 1`, …).
    pub episodes: u64,
    /// Time headways are read only above this speed, m/s (at a standstill a headway is infinite).
    pub min_speed: f32,
    /// Time headways above this are free driving, not following, and left out, s.
    pub max_headway_s: f32,
}

impl Default for HumanConfig {
    fn default() -> Self {
        Self { scenario: Scenario::Default, agents: 20, episodes: 5, min_speed: 5.0, max_headway_s: 10.0 }
    }
}

/// The distributions of one driver.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HumanReport {
    /// Time headway (front to front: `(gap + vehicle length) / v`), s, of agents following a leader.
    pub time_headway_s: Option<Quantiles>,
    /// Share of those headways within 1–2 s.
    pub headway_share_1_to_2_s: f32,
    /// Share of those headways below 1 s.
    pub headway_share_below_1_s: f32,
    /// Commanded acceleration, m/s², every agent decision.
    pub acceleration: Option<Quantiles>,
    /// Share of decisions braking harder than 3 m/s².
    pub share_braking_over_3: f32,
    /// Share of decisions accelerating harder than 2 m/s².
    pub share_accelerating_over_2: f32,
    /// Jerk (change of acceleration between consecutive decisions over the interval), m/s³.
    pub jerk: Option<Quantiles>,
    /// Share of |jerk| above 2 m/s³.
    pub share_abs_jerk_over_2: f32,
    /// Collisions over every episode.
    pub collisions: u32,
    /// Histograms for the figures: `(bin centre, share)`.
    #[serde(skip)]
    pub histograms: Histograms,
}

/// The histograms of a [`HumanReport`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Histograms {
    /// Time headway, 0–6 s in 0.2 s bins.
    pub time_headway_s: Vec<(f32, f32)>,
    /// Acceleration, −5…5 m/s² in 0.25 bins.
    pub acceleration: Vec<(f32, f32)>,
    /// Jerk, −10…10 m/s³ in 0.5 bins.
    pub jerk: Vec<(f32, f32)>,
}

/// The distributions of `driver` on `base`'s road (the scenario of `cfg`).
pub fn distributions(
    driver: &mut dyn Driver,
    base: &SegmentConfig,
    cfg: &HumanConfig,
    seed: u64,
) -> Result<HumanReport> {
    let mut road = cfg.scenario.config(base, cfg.agents);
    if let Some(layout) = driver.layout() {
        road.observation.layout = layout;
    }
    let dt = road.road.decision_interval_s;
    let agents = road.traffic.vehicles;
    let (mut headways, mut accelerations, mut jerks) = (Vec::new(), Vec::new(), Vec::new());
    let mut collisions = 0;
    for e in 0..cfg.episodes {
        let mut segment = [Segment::new(road.clone(), seed + e)?];
        // Each agent's acceleration at the last decision it was on the road, with that decision.
        let mut last: Vec<Option<(u32, f32)>> = vec![None; agents];
        let metrics = rollout(&mut segment, &[0], driver, |_, seg| {
            let decision = seg.decision();
            let mut ahead: Option<(f32, f32)> = None; // the front and speed of the vehicle ahead
            for v in seg.vehicles() {
                if v.scripted.is_none() {
                    let k = v.agent as usize;
                    accelerations.push(v.acceleration);
                    if let Some((d, a)) = last[k]
                        && d + 1 == decision
                    {
                        jerks.push((v.acceleration - a) / dt);
                    }
                    last[k] = Some((decision, v.acceleration));
                    if let Some((front, _)) = ahead
                        && v.speed >= cfg.min_speed
                    {
                        let headway = (front - v.x) / v.speed;
                        if headway <= cfg.max_headway_s {
                            headways.push(headway);
                        }
                    }
                }
                ahead = Some((v.x, v.speed));
            }
        })?;
        collisions += metrics[0].segment.collisions;
    }
    let abs_jerk: Vec<f32> = jerks.iter().map(|j: &f32| j.abs()).collect();
    Ok(HumanReport {
        time_headway_s: Quantiles::of(&headways),
        headway_share_1_to_2_s: share(&headways, |h| (1.0..=2.0).contains(&h)),
        headway_share_below_1_s: share(&headways, |h| h < 1.0),
        acceleration: Quantiles::of(&accelerations),
        share_braking_over_3: share(&accelerations, |a| a < -3.0),
        share_accelerating_over_2: share(&accelerations, |a| a > 2.0),
        jerk: Quantiles::of(&jerks),
        share_abs_jerk_over_2: share(&abs_jerk, |j| j > 2.0),
        collisions,
        histograms: Histograms {
            time_headway_s: histogram(&headways, 0.0, 6.0, 30),
            acceleration: histogram(&accelerations, -5.0, 5.0, 40),
            jerk: histogram(&jerks, -10.0, 10.0, 40),
        },
    })
}
