//! Training events (docs/ROAD.md, "Qualified"), their configs: scripted, non-learning vehicles and entry variations, drawn
//! once per episode from the segment's seed, so that training traffic shows what drivers meet off the
//! paper's benign road: a vehicle ahead braking hard (possibly to a stop), a stopped vehicle on the lane,
//! slow vehicles, stop-and-go waves, and dense, slow entries.
//!
//! Every family has a per-episode `probability`; [`EventsConfig::off`] (the `paper` scenario) draws
//! nothing, and the segment then consumes no random numbers for events, so its trajectories are exactly
//! those of the plain road. Scripted vehicles follow a speed plan (cruise, brake, hold, resume) and keep
//! off the vehicle ahead with the IDM interaction term, so they never steer into an agent on purpose.
//!
//! In TOML, under the run config's `[traffic.events]`:
//! ```toml
//! [traffic.events.hard_braking]
//! probability = 0.5
//! deceleration = { kind = "uniform", low = 2.0, high = 5.0 }
//! [traffic.events.stopped_vehicle]
//! probability = 0.0   # off
//! ```

use crate::dist::Dist;
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// A vehicle ahead that cruises, then brakes hard for a drawn time (often to a stop), holds, resumes, and
/// does it again after a drawn cruise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HardBraking {
    /// Chance per episode.
    pub probability: f64,
    /// Scripted vehicles added to the entry queue when it happens.
    pub count: u32,
    /// Where each enters in the queue: 0 first, 1 last (a fraction of the queue).
    pub queue_position: Dist,
    /// Entry and cruise speed, m/s.
    pub cruise_speed: Dist,
    /// Seconds of cruising before each braking (from its entry, then from each resume).
    pub brake_after_s: Dist,
    /// Braking deceleration, m/s² (up to the action limit).
    pub deceleration: Dist,
    /// Seconds of braking (the speed reached is `max(cruise − deceleration × duration, 0)`).
    pub duration_s: Dist,
    /// Seconds held at the speed reached (standing, when it reached 0).
    pub hold_s: Dist,
    /// Acceleration back to the cruise speed, m/s².
    pub resume_acceleration: Dist,
}

impl Default for HardBraking {
    fn default() -> Self {
        Self {
            probability: 0.5,
            count: 2,
            queue_position: Dist::uniform(0.0, 1.0),
            cruise_speed: Dist::uniform(22.0, 34.0),
            brake_after_s: Dist::uniform(3.0, 25.0),
            deceleration: Dist::uniform(2.0, 5.0),
            duration_s: Dist::uniform(1.0, 12.0),
            hold_s: Dist::uniform(0.0, 8.0),
            resume_acceleration: Dist::uniform(1.0, 2.5),
        }
    }
}

/// A vehicle standing on the lane at a drawn position for a drawn time, then driving off. It appears only
/// where the vehicle behind it can still stop (at `stopping_deceleration` after one decision of
/// reaction); until then its appearance waits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StoppedVehicle {
    /// Chance per episode.
    pub probability: f64,
    /// Stopped vehicles per episode when it happens.
    pub count: u32,
    /// Position of its front, m from the entry (kept inside the road).
    pub position_m: Dist,
    /// Episode time at which it appears, s.
    pub appear_at_s: Dist,
    /// Seconds it stands.
    pub duration_s: Dist,
    /// Speed it drives off to, m/s.
    pub resume_speed: Dist,
    /// Acceleration when it drives off, m/s².
    pub resume_acceleration: Dist,
    /// It appears only if the vehicle behind can stop braking at this, m/s².
    pub stopping_deceleration: f32,
}

impl Default for StoppedVehicle {
    fn default() -> Self {
        Self {
            probability: 0.4,
            count: 1,
            position_m: Dist::uniform(300.0, 1800.0),
            appear_at_s: Dist::uniform(0.0, 60.0),
            duration_s: Dist::uniform(5.0, 25.0),
            resume_speed: Dist::uniform(20.0, 30.0),
            resume_acceleration: Dist::uniform(1.0, 2.5),
            stopping_deceleration: 4.0,
        }
    }
}

/// Slow vehicles (a truck) that keep a drawn speed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SlowVehicle {
    /// Chance per episode.
    pub probability: f64,
    /// Scripted vehicles added to the entry queue when it happens.
    pub count: u32,
    /// Where each enters in the queue: 0 first, 1 last.
    pub queue_position: Dist,
    /// Its speed, m/s.
    pub speed: Dist,
}

impl Default for SlowVehicle {
    fn default() -> Self {
        Self { probability: 0.4, count: 1, queue_position: Dist::uniform(0.0, 1.0), speed: Dist::uniform(15.0, 25.0) }
    }
}

/// A vehicle that alternates between a high and a low speed: the vehicles behind it form a stop-and-go
/// wave.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StopAndGo {
    /// Chance per episode.
    pub probability: f64,
    /// Scripted vehicles added to the entry queue when it happens.
    pub count: u32,
    /// Where each enters in the queue: 0 first, 1 last.
    pub queue_position: Dist,
    /// The high speed (and entry speed), m/s.
    pub high_speed: Dist,
    /// The low speed, m/s (0 stops).
    pub low_speed: Dist,
    /// Seconds at the high speed.
    pub high_s: Dist,
    /// Seconds at the low speed.
    pub low_s: Dist,
    /// Deceleration to the low speed, m/s².
    pub deceleration: Dist,
    /// Acceleration to the high speed, m/s².
    pub acceleration: Dist,
}

impl Default for StopAndGo {
    fn default() -> Self {
        Self {
            probability: 0.3,
            count: 1,
            queue_position: Dist::uniform(0.0, 1.0),
            high_speed: Dist::uniform(20.0, 32.0),
            low_speed: Dist::uniform(0.0, 8.0),
            high_s: Dist::uniform(4.0, 15.0),
            low_s: Dist::uniform(1.0, 8.0),
            deceleration: Dist::uniform(1.5, 4.0),
            acceleration: Dist::uniform(1.0, 2.5),
        }
    }
}

/// Dense, slow entries: for the whole episode, every vehicle enters at a short headway and a drawn,
/// possibly low, speed, with a higher evaluated risk allowed at entry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DenseEntry {
    /// Chance per episode.
    pub probability: f64,
    /// Entry speed, m/s (replaces `traffic.initial_speed`).
    pub initial_speed: Dist,
    /// Entry headway, s (replaces `traffic.entry_headway_s`).
    pub entry_headway_s: Dist,
    /// Evaluated risk allowed at entry (replaces `traffic.entry_max_risk`).
    pub entry_max_risk: f32,
    /// Smallest bumper-to-bumper gap at entry, m (a slow entry's `v × headway` can be tiny).
    pub min_gap_m: f32,
    /// A vehicle enters only where it could still match its leader's speed braking at this after one
    /// decision of reaction, m/s² (the higher entry risk must not make a collision unavoidable).
    pub stopping_deceleration: f32,
}

impl Default for DenseEntry {
    fn default() -> Self {
        Self {
            probability: 0.3,
            initial_speed: Dist::uniform(0.0, 36.0),
            entry_headway_s: Dist::uniform(0.8, 1.5),
            entry_max_risk: 2.5,
            min_gap_m: 5.0,
            stopping_deceleration: 4.0,
        }
    }
}

/// Every event family, each with its chance per episode (docs/ROAD.md, "Qualified").
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EventsConfig {
    /// A vehicle ahead braking hard.
    pub hard_braking: HardBraking,
    /// A stopped vehicle on the lane.
    pub stopped_vehicle: StoppedVehicle,
    /// Slow vehicles.
    pub slow_vehicle: SlowVehicle,
    /// Stop-and-go waves.
    pub stop_and_go: StopAndGo,
    /// Dense, slow entries.
    pub dense_entry: DenseEntry,
}

impl EventsConfig {
    /// No events: the paper's plain road.
    pub fn off() -> Self {
        let mut e = Self::default();
        e.hard_braking.probability = 0.0;
        e.stopped_vehicle.probability = 0.0;
        e.slow_vehicle.probability = 0.0;
        e.stop_and_go.probability = 0.0;
        e.dense_entry.probability = 0.0;
        e
    }

    /// Whether no family can happen.
    pub fn is_off(&self) -> bool {
        self.families().iter().all(|&(_, p, _)| p == 0.0) && self.dense_entry.probability == 0.0
    }

    /// Scripted vehicle slots a segment needs at most.
    pub fn max_scripted(&self) -> usize {
        self.families().iter().filter(|&&(_, p, _)| p > 0.0).map(|&(_, _, c)| c as usize).sum()
    }

    fn families(&self) -> [(&'static str, f64, u32); 4] {
        [
            ("hard_braking", self.hard_braking.probability, self.hard_braking.count),
            ("stopped_vehicle", self.stopped_vehicle.probability, self.stopped_vehicle.count),
            ("slow_vehicle", self.slow_vehicle.probability, self.slow_vehicle.count),
            ("stop_and_go", self.stop_and_go.probability, self.stop_and_go.count),
        ]
    }

    /// Refuses values that cannot be drawn or driven, naming the field (`prefix` is the section's path).
    pub fn validate(&self, prefix: &str, max_speed: f32, max_acceleration: f32) -> Result<()> {
        let f = |name: &str| format!("{prefix}.{name}");
        let speed = |name: &str, d: &Dist| d.validate_within(&f(name), 1, 0.0, max_speed as f64);
        let positive = |name: &str, d: &Dist| d.validate_within(&f(name), 1, 1e-3, f64::MAX);
        let non_negative = |name: &str, d: &Dist| d.validate_within(&f(name), 1, 0.0, f64::MAX);
        let rate = |name: &str, d: &Dist| d.validate_within(&f(name), 1, 1e-3, max_acceleration as f64);
        let fraction = |name: &str, d: &Dist| d.validate_within(&f(name), 1, 0.0, 1.0);
        for (name, p, count) in self.families().into_iter().chain([("dense_entry", self.dense_entry.probability, 1)]) {
            if !(p.is_finite() && (0.0..=1.0).contains(&p)) {
                return Err(Error::config(f(&format!("{name}.probability")), format!("{p} must be in [0, 1]")));
            }
            if count > 64 {
                return Err(Error::config(f(&format!("{name}.count")), format!("{count} is above 64")));
            }
        }
        let h = &self.hard_braking;
        fraction("hard_braking.queue_position", &h.queue_position)?;
        speed("hard_braking.cruise_speed", &h.cruise_speed)?;
        positive("hard_braking.brake_after_s", &h.brake_after_s)?;
        rate("hard_braking.deceleration", &h.deceleration)?;
        positive("hard_braking.duration_s", &h.duration_s)?;
        non_negative("hard_braking.hold_s", &h.hold_s)?;
        rate("hard_braking.resume_acceleration", &h.resume_acceleration)?;
        let s = &self.stopped_vehicle;
        non_negative("stopped_vehicle.position_m", &s.position_m)?;
        non_negative("stopped_vehicle.appear_at_s", &s.appear_at_s)?;
        positive("stopped_vehicle.duration_s", &s.duration_s)?;
        speed("stopped_vehicle.resume_speed", &s.resume_speed)?;
        rate("stopped_vehicle.resume_acceleration", &s.resume_acceleration)?;
        if !(s.stopping_deceleration.is_finite() && s.stopping_deceleration > 0.0) {
            return Err(Error::config(f("stopped_vehicle.stopping_deceleration"), "must be a positive number"));
        }
        let w = &self.slow_vehicle;
        fraction("slow_vehicle.queue_position", &w.queue_position)?;
        speed("slow_vehicle.speed", &w.speed)?;
        let g = &self.stop_and_go;
        fraction("stop_and_go.queue_position", &g.queue_position)?;
        speed("stop_and_go.high_speed", &g.high_speed)?;
        speed("stop_and_go.low_speed", &g.low_speed)?;
        positive("stop_and_go.high_s", &g.high_s)?;
        non_negative("stop_and_go.low_s", &g.low_s)?;
        rate("stop_and_go.deceleration", &g.deceleration)?;
        rate("stop_and_go.acceleration", &g.acceleration)?;
        let d = &self.dense_entry;
        speed("dense_entry.initial_speed", &d.initial_speed)?;
        non_negative("dense_entry.entry_headway_s", &d.entry_headway_s)?;
        if !(d.entry_max_risk.is_finite() && d.entry_max_risk > 0.0) {
            return Err(Error::config(f("dense_entry.entry_max_risk"), "must be a positive number"));
        }
        if !(d.stopping_deceleration.is_finite() && d.stopping_deceleration > 0.0) {
            return Err(Error::config(f("dense_entry.stopping_deceleration"), "must be a positive number"));
        }
        if !(d.min_gap_m.is_finite() && d.min_gap_m >= 0.0) {
            return Err(Error::config(f("dense_entry.min_gap_m"), "must be ≥ 0"));
        }
        Ok(())
    }
}
