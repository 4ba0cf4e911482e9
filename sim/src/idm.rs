//! Intelligent Driver Model (Treiber et al. 2000): the classical human-driver reference.

use crate::observation::DriverState;
use serde::{Deserialize, Serialize};

/// IDM parameters (docs/ROAD.md); the desired speed v0 is each driver's own v*.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Idm {
    /// Desired time headway T, s.
    pub time_headway_s: f32,
    /// Jam distance s0, m.
    pub min_gap_m: f32,
    /// Maximum acceleration a, m/s².
    pub max_acceleration: f32,
    /// Comfortable deceleration b, m/s².
    pub comfortable_deceleration: f32,
    /// Free-road exponent.
    pub exponent: f32,
}

impl Default for Idm {
    fn default() -> Self {
        Self {
            time_headway_s: 1.5,
            min_gap_m: 2.0,
            max_acceleration: 1.0,
            comfortable_deceleration: 1.5,
            exponent: 4.0,
        }
    }
}

impl Idm {
    /// IDM acceleration, m/s²: `a·[1 − (v/v0)^δ − (s*/s)²]` with
    /// `s* = s0 + max(0, v·T + v·Δv / (2·√(a·b)))`.
    pub fn acceleration(&self, d: &DriverState) -> f32 {
        let v = d.speed;
        let free = 1.0 - (v / d.desired_speed).powf(self.exponent);
        let interaction = d.leaders[0].map_or(0.0, |l| self.interaction(v, l));
        self.max_acceleration * (free - interaction)
    }

    /// The interaction term `(s*/s)²` of a driver at `speed` behind `leader`, with
    /// `s* = s0 + max(0, v·T + v·Δv / (2·√(a·b)))`.
    pub fn interaction(&self, speed: f32, leader: crate::observation::Leader) -> f32 {
        let dv = speed - leader.speed;
        let s_star = self.min_gap_m
            + (speed * self.time_headway_s
                + speed * dv / (2.0 * (self.max_acceleration * self.comfortable_deceleration).sqrt()))
            .max(0.0);
        (s_star / leader.gap.max(0.01)).powi(2)
    }

    /// The action `u ∈ [−1, 1]` that commands the IDM acceleration on a road whose action +1 means
    /// `max_acceleration` m/s².
    pub fn action(&self, d: &DriverState, max_acceleration: f32) -> f32 {
        (self.acceleration(d) / max_acceleration).clamp(-1.0, 1.0)
    }
}
