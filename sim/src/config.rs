//! Typed configuration of a road segment, with the defaults of `docs/ROAD.md`, and of the traffic-flow
//! lanes (a ring, a platoon behind a scripted head).
//!
//! Every struct is serde-(de)serialisable (TOML), has `Default`, and is checked by
//! [`SegmentConfig::validate`] before a segment is built.

use crate::dist::Dist;
use crate::error::{Error, Result};
use crate::events::EventsConfig;
use crate::observation::{Layout, ZoneGeometry};
use serde::{Deserialize, Serialize};

/// Geometry and kinematics of the road.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RoadConfig {
    /// Segment length L, m (paper: 2 km).
    pub length_m: f32,
    /// Speed limit, m/s (130 km/h): scales speeds in the observation and fills empty zones.
    pub speed_limit: f32,
    /// Vehicle length, m.
    pub vehicle_length_m: f32,
    /// Hard speed cap of the integrator, m/s.
    pub max_speed: f32,
    /// Seconds between two decisions; the action is held over the sub-steps.
    pub decision_interval_s: f32,
    /// Physics sub-steps per decision; collisions are checked at each.
    pub substeps: u32,
    /// Acceleration of an action of +1, m/s² (the map is symmetric: −1 brakes as hard).
    pub max_acceleration: f32,
    /// Control-zone width is `max(v × zone_headway_s, zone_min_width_m)` (ArchiSim).
    pub zone_headway_s: f32,
    /// Smallest control-zone width, m.
    pub zone_min_width_m: f32,
}

impl Default for RoadConfig {
    fn default() -> Self {
        Self {
            length_m: 2000.0,
            speed_limit: 36.11,
            vehicle_length_m: 5.0,
            max_speed: 50.0,
            decision_interval_s: 0.5,
            substeps: 5,
            max_acceleration: 5.0,
            zone_headway_s: 1.5,
            zone_min_width_m: 10.0,
        }
    }
}

impl RoadConfig {
    /// Refuses any value that cannot drive vehicles, naming the field; the length is the segment's
    /// business ([`SegmentConfig::validate`]), a ring has its own.
    pub fn validate(&self) -> Result<()> {
        positive("road.speed_limit", self.speed_limit)?;
        positive("road.vehicle_length_m", self.vehicle_length_m)?;
        positive("road.max_speed", self.max_speed)?;
        positive("road.decision_interval_s", self.decision_interval_s)?;
        positive("road.max_acceleration", self.max_acceleration)?;
        positive("road.zone_headway_s", self.zone_headway_s)?;
        positive("road.zone_min_width_m", self.zone_min_width_m)?;
        if self.substeps == 0 {
            return Err(Error::config("road.substeps", "must be at least 1"));
        }
        Ok(())
    }

    /// How this road draws its control zones.
    pub fn zone_geometry(&self) -> ZoneGeometry {
        ZoneGeometry {
            headway_s: self.zone_headway_s,
            min_width_m: self.zone_min_width_m,
            speed_limit: self.speed_limit,
        }
    }
}

/// What the drivers observe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObservationConfig {
    /// Observation layout (docs/ROAD.md, "Observation"): 3, features monotone in every gap and leader speed
    /// (the default); 2, the paper's features with a 1 m/s speed floor (the `paper` profile); 1, the
    /// paper's features exactly.
    pub layout: Layout,
}

/// When an episode ends (every end is a truncation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeConfig {
    /// Decisions before the time limit (1200 × 0.5 s = 600 s).
    pub max_decisions: u32,
    /// The episode ends once the entry has been blocked this long, s.
    pub entry_blocked_limit_s: f32,
    /// Below this speed a vehicle counts as standing, m/s.
    pub standstill_speed: f32,
    /// The episode ends once every vehicle on the road has stood this long, s.
    pub standstill_limit_s: f32,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        Self { max_decisions: 1200, entry_blocked_limit_s: 60.0, standstill_speed: 1.0, standstill_limit_s: 20.0 }
    }
}

/// How many vehicles there are and how they enter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrafficConfig {
    /// Agent slots on the segment; every one enters once per episode, in slot order.
    pub vehicles: usize,
    /// Entry speed v_init, m/s (paper: U[28, 36]).
    pub initial_speed: Dist,
    /// Entry needs a gap of at least v_init × this headway, s.
    pub entry_headway_s: Dist,
    /// Entry also needs the evaluated risk at entry below this.
    pub entry_max_risk: f32,
    /// Training events: scripted vehicles and entry variations drawn per episode (`[traffic.events]`;
    /// on by default, off in the `paper` scenario).
    pub events: EventsConfig,
}

impl Default for TrafficConfig {
    fn default() -> Self {
        Self {
            vehicles: 10,
            initial_speed: Dist::uniform(28.0, 36.0),
            entry_headway_s: Dist::uniform(1.5, 3.0),
            entry_max_risk: 1.0,
            events: EventsConfig::default(),
        }
    }
}

/// The terminal reward of a collision (docs/ROAD.md, "Risk and reward"). A collision must cost more than any
/// continuation: every other reward lies in [−1, 1], so a continuation is worth at least −1/(1 − γ)
/// (−6.7 at γ = 0.85). The crashing driver gets
/// `−(collision_penalty + collision_penalty_per_mps × closing speed at impact)`, so braking also pays in
/// a crash that can no longer be avoided (it lowers the impact speed).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// Fixed part of the collision penalty (the paper's road: 1, inside the clamp).
    pub collision_penalty: f32,
    /// Extra penalty per m/s of closing speed at impact.
    pub collision_penalty_per_mps: f32,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self { collision_penalty: 10.0, collision_penalty_per_mps: 0.2 }
    }
}

impl RewardConfig {
    /// The paper's reward: a collision gives −1, like a clamped decision at high risk.
    pub fn paper() -> Self {
        Self { collision_penalty: 1.0, collision_penalty_per_mps: 0.0 }
    }

    /// The reward of a collision at `closing_speed` m/s.
    pub fn collision(&self, closing_speed: f32) -> f32 {
        -(self.collision_penalty + self.collision_penalty_per_mps * closing_speed.max(0.0))
    }
}

/// The intrinsic motivations, drawn once per agent per episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotivationConfig {
    /// Desired speed v* as a factor of the speed limit (paper: N(1, 0.03)).
    pub desired_speed_factor: Dist,
    /// Accepted risk δ (U[1, 2]; see docs/ROAD.md on the paper's N(1.5, 2)).
    pub risk_threshold: Dist,
}

impl MotivationConfig {
    /// Refuses distributions that cannot draw motivations for `vehicles` drivers, naming the field.
    pub fn validate(&self, vehicles: usize) -> Result<()> {
        self.desired_speed_factor.validate("motivation.desired_speed_factor", vehicles)?;
        let (lo, _) = self.desired_speed_factor.support();
        if lo <= 0.0 {
            return Err(Error::config(
                "motivation.desired_speed_factor",
                format!("draws can be {lo}, but a desired speed must be positive"),
            ));
        }
        self.risk_threshold.validate("motivation.risk_threshold", vehicles)?;
        let (lo, _) = self.risk_threshold.support();
        if lo <= 0.0 {
            return Err(Error::config(
                "motivation.risk_threshold",
                format!("draws can be {lo}, but an accepted risk must be positive"),
            ));
        }
        Ok(())
    }
}

impl Default for MotivationConfig {
    fn default() -> Self {
        Self { desired_speed_factor: Dist::normal(1.0, 0.03), risk_threshold: Dist::uniform(1.0, 2.0) }
    }
}

/// Everything one segment needs.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegmentConfig {
    /// Geometry and kinematics.
    pub road: RoadConfig,
    /// Episode ends.
    pub episode: EpisodeConfig,
    /// Vehicles and entry.
    pub traffic: TrafficConfig,
    /// Motivations.
    pub motivation: MotivationConfig,
    /// The collision penalty.
    pub reward: RewardConfig,
    /// The observation layout.
    pub observation: ObservationConfig,
}

/// Refuses `v` for `field` unless it is a finite positive number.
pub(crate) fn positive(field: &str, v: f32) -> Result<()> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(Error::config(field, format!("{v} must be a positive number"))) }
}

impl SegmentConfig {
    /// The default road with `vehicles` agents.
    pub fn with_vehicles(vehicles: usize) -> Self {
        let mut c = Self::default();
        c.traffic.vehicles = vehicles;
        c
    }

    /// The paper's plain road (no training events) with `vehicles` agents.
    pub fn paper(vehicles: usize) -> Self {
        let mut c = Self::with_vehicles(vehicles);
        c.traffic.events = EventsConfig::off();
        c
    }

    /// Seconds per physics sub-step.
    pub fn substep_s(&self) -> f32 {
        self.road.decision_interval_s / self.road.substeps as f32
    }

    /// Refuses any value that cannot drive a road, naming the field.
    pub fn validate(&self) -> Result<()> {
        let r = &self.road;
        positive("road.length_m", r.length_m)?;
        r.validate()?;
        let e = &self.episode;
        if e.max_decisions == 0 {
            return Err(Error::config("episode.max_decisions", "must be at least 1"));
        }
        positive("episode.entry_blocked_limit_s", e.entry_blocked_limit_s)?;
        positive("episode.standstill_limit_s", e.standstill_limit_s)?;
        if !(e.standstill_speed.is_finite() && e.standstill_speed >= 0.0) {
            return Err(Error::config("episode.standstill_speed", format!("{} must be ≥ 0", e.standstill_speed)));
        }
        let t = &self.traffic;
        let n = t.vehicles;
        if n == 0 {
            return Err(Error::config("traffic.vehicles", "must be at least 1"));
        }
        if n > u32::MAX as usize {
            return Err(Error::config("traffic.vehicles", "too many"));
        }
        t.initial_speed.validate_within("traffic.initial_speed", n, 0.0, r.max_speed as f64)?;
        t.entry_headway_s.validate_within("traffic.entry_headway_s", n, 0.0, f64::MAX)?;
        positive("traffic.entry_max_risk", t.entry_max_risk)?;
        t.events.validate("traffic.events", r.max_speed, r.max_acceleration)?;
        let w = &self.reward;
        if !(w.collision_penalty.is_finite() && w.collision_penalty >= 0.0) {
            return Err(Error::config("reward.collision_penalty", format!("{} must be ≥ 0", w.collision_penalty)));
        }
        if !(w.collision_penalty_per_mps.is_finite() && w.collision_penalty_per_mps >= 0.0) {
            return Err(Error::config(
                "reward.collision_penalty_per_mps",
                format!("{} must be ≥ 0", w.collision_penalty_per_mps),
            ));
        }
        self.motivation.validate(n)
    }
}

/// A closed single-lane ring.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RingConfig {
    /// Circumference, m.
    pub length_m: f32,
    /// Vehicles on it (at least 3: two leaders other than itself).
    pub vehicles: usize,
    /// Everyone starts evenly spaced at `gap / initial_headway_s` m/s (at most 70 % of the speed limit).
    pub initial_headway_s: f32,
    /// Each start position is moved by a uniform draw in `±jitter_m` (the perturbation that lets a wave
    /// form on an unstable ring); at most a quarter of the even gap.
    pub jitter_m: f32,
    /// Standard deviation of a Gaussian acceleration noise added to every decision, m/s² (0: none).
    pub noise_m_s2: f32,
}

impl Default for RingConfig {
    fn default() -> Self {
        Self { length_m: 2000.0, vehicles: 40, initial_headway_s: 2.0, jitter_m: 0.5, noise_m_s2: 0.0 }
    }
}

impl RingConfig {
    /// Vehicles per km.
    pub fn density_per_km(&self) -> f32 {
        self.vehicles as f32 * 1000.0 / self.length_m
    }
}

/// A sinusoidal speed disturbance of a platoon's head: `v(t) = base − amplitude · sin(2π f (t − start))`
/// for `periods` periods (it brakes first), the base speed before and after.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Disturbance {
    /// Speed amplitude, m/s.
    pub amplitude: f32,
    /// Frequency, Hz.
    pub frequency_hz: f32,
    /// Periods it lasts.
    pub periods: f32,
    /// When it starts, s.
    pub start_s: f32,
}

impl Default for Disturbance {
    fn default() -> Self {
        Self { amplitude: 3.0, frequency_hz: 0.05, periods: 1.0, start_s: 120.0 }
    }
}

impl Disturbance {
    /// When it ends, s.
    pub fn end_s(&self) -> f32 {
        self.start_s + self.periods / self.frequency_hz
    }

    /// Its peak acceleration, `amplitude · 2π f`, m/s² (the head follows its profile exactly, even past
    /// the road's acceleration limit: it is the input signal, not a driver).
    pub fn peak_acceleration(&self) -> f32 {
        self.amplitude * std::f32::consts::TAU * self.frequency_hz
    }
}

/// A platoon: a scripted head vehicle at a base speed with an optional [`Disturbance`], and followers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlatoonConfig {
    /// Followers behind the head (the drivers).
    pub followers: usize,
    /// The head's speed outside the disturbance, m/s; every follower starts at it.
    pub base_speed: f32,
    /// Followers start this far behind their leader (bumper to bumper), m.
    pub initial_gap_m: f32,
    /// The head's disturbance; `None`: it drives at the base speed throughout.
    pub disturbance: Option<Disturbance>,
}

impl Default for PlatoonConfig {
    fn default() -> Self {
        Self { followers: 10, base_speed: 20.0, initial_gap_m: 40.0, disturbance: Some(Disturbance::default()) }
    }
}

impl PlatoonConfig {
    /// The head's speed at `t` s.
    pub fn head_speed(&self, t: f64) -> f32 {
        let Some(d) = self.disturbance else { return self.base_speed };
        let since = t - d.start_s as f64;
        if since <= 0.0 || since >= (d.periods / d.frequency_hz) as f64 {
            return self.base_speed;
        }
        let phase = std::f64::consts::TAU * d.frequency_hz as f64 * since;
        (self.base_speed as f64 - d.amplitude as f64 * phase.sin()).max(0.0) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(c: &SegmentConfig) -> String {
        match c.validate() {
            Err(Error::Config { field, .. }) => field,
            other => panic!("expected a config error, got {other:?}"),
        }
    }

    #[test]
    fn defaults_are_valid() {
        SegmentConfig::default().validate().unwrap();
    }

    #[test]
    fn bad_values_name_their_field() {
        let mut c = SegmentConfig::default();
        c.road.length_m = 0.0;
        assert_eq!(field_of(&c), "road.length_m");
        let mut c = SegmentConfig::default();
        c.road.speed_limit = -3.0;
        assert_eq!(field_of(&c), "road.speed_limit");
        let mut c = SegmentConfig::default();
        c.road.speed_limit = f32::NAN;
        assert_eq!(field_of(&c), "road.speed_limit");
        let mut c = SegmentConfig::default();
        c.traffic.vehicles = 0;
        assert_eq!(field_of(&c), "traffic.vehicles");
        let mut c = SegmentConfig::default();
        c.motivation.risk_threshold = Dist::normal(1.5, f64::NAN);
        assert_eq!(field_of(&c), "motivation.risk_threshold.std");
        let mut c = SegmentConfig::default();
        c.motivation.risk_threshold = Dist::normal(1.5, -1.0);
        assert_eq!(field_of(&c), "motivation.risk_threshold.std");
        let mut c = SegmentConfig::default();
        c.motivation.risk_threshold = Dist::normal(1.5, 2.0); // the paper's text: negative a quarter of the time
        assert_eq!(field_of(&c), "motivation.risk_threshold");
        let mut c = SegmentConfig::default();
        c.motivation.desired_speed_factor = Dist::PerAgent { values: vec![] };
        assert_eq!(field_of(&c), "motivation.desired_speed_factor.values");
        let mut c = SegmentConfig::default();
        c.road.substeps = 0;
        assert_eq!(field_of(&c), "road.substeps");
        let mut c = SegmentConfig::default();
        c.traffic.initial_speed = Dist::uniform(28.0, 80.0);
        assert_eq!(field_of(&c), "traffic.initial_speed");
    }

    #[test]
    fn toml_round_trip_and_unknown_fields() {
        let c = SegmentConfig::with_vehicles(7);
        let text = toml::to_string(&c).unwrap();
        let back: SegmentConfig = toml::from_str(&text).unwrap();
        assert_eq!(back, c);
        let partial: SegmentConfig = toml::from_str("[road]\nlength_m = 500.0\n").unwrap();
        assert_eq!(partial.road.length_m, 500.0);
        assert_eq!(partial.traffic, TrafficConfig::default());
        assert!(toml::from_str::<SegmentConfig>("[road]\nlenght_m = 500.0\n").is_err());
    }
}
