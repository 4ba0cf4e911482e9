//! The safety envelope: `a = min(π(o), a_safe)`, where `a_safe` is the largest acceleration for the next
//! decision after which the driver can still stop behind its leader whatever the leader does, as long as
//! it brakes no harder than `B` (Gipps 1981; SUMO's `maximumSafeStopSpeed` with a reaction time of one
//! decision; the longitudinal safe distance of RSS, Shalev-Shwartz et al. 2017, is the same rule).
//!
//! The rule. The driver holds `a` for one decision interval `T`, then brakes at `b_e = min(b, B)` (`b` its
//! own braking limit); the leader brakes at `B` from now until it stops (the worst it can do: any other
//! leader is ahead of this one at every instant). With `a ≥ −B` the gap is concave while both move and
//! falls once only the driver moves, so it is smallest at one of three instants: now (the gap `s`), after
//! the interval, and when both have stopped. `a_safe` is the largest `a` that keeps the gap after the
//! interval ≥ 0 and the final gap ≥ the standstill margin `s0`:
//!
//! - after the interval: `(v + v′)·T/2 ≤ s + x_l(T)`, with `v′ = v + a·T` and `x_l(T)` the leader's
//!   distance under braking at `B` (`v_l·T − B·T²/2`, or `v_l²/(2B)` once stopped);
//! - at the end: `(v + v′)·T/2 + v′²/(2·b_e) ≤ s + v_l²/(2B) − s0`, a quadratic in `v′`; when no
//!   `v′ ≥ 0` meets it, the driver must stop within the interval: `a = −v²/(2·(s + v_l²/(2B) − s0))`.
//!
//! Braking with `b_e ≤ B` (rather than `b`) is what makes "the smallest gap is at an end" true when the
//! leader brakes more gently than the driver could; with the default `B = b` both are the road's action limit. From a *safe* state (one where `a_safe ≥ −b_e`) the rule stays feasible: after any `a ≤ a_safe`
//! the plan "brake at `b_e`" still satisfies both conditions, so the next `a_safe ≥ −b_e` too, and the
//! driver never collides (the property test in `tests.rs` drives this against leaders that brake at up to
//! `B`, with a driver that always asks for full acceleration).

use crate::config::RoadConfig;
use crate::error::{Error, Result};
use crate::observation::DriverState;
use serde::{Deserialize, Serialize};

/// `[safety]`: whether the policy's actions pass through the envelope, and its two numbers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SafetyConfig {
    /// Cap every policy action at the envelope's safe acceleration (training actors, evaluation, the
    /// `Policy` service, `genepi eval`, Python's `Policy.act_states`).
    pub envelope: bool,
    /// Hardest braking assumed of the vehicle ahead, m/s²; unset: the road's `max_acceleration`, the
    /// hardest any vehicle on the simulator brakes (agents' actions and scripted vehicles alike).
    pub leader_deceleration_mps2: Option<f32>,
    /// Gap the envelope keeps once both have stopped, m.
    pub standstill_margin_m: f32,
    /// Training only: reward taken from a decision per unit of action (5 m/s²) by which the policy's
    /// noise-free action exceeded the envelope (a shield's intervention penalty, Alshiekh et al. 2018), so
    /// that the policy learns to drive inside the envelope rather than lean on it.
    pub intervention_penalty: f32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self { envelope: true, leader_deceleration_mps2: None, standstill_margin_m: 2.0, intervention_penalty: 0.0 }
    }
}

impl SafetyConfig {
    /// Refuses numbers the rule cannot use, naming the field under `prefix` (e.g. `safety`).
    pub fn validate(&self, prefix: &str) -> Result<()> {
        if let Some(b) = self.leader_deceleration_mps2
            && !(b.is_finite() && b > 0.0)
        {
            return Err(Error::config(
                format!("{prefix}.leader_deceleration_mps2"),
                format!("{b} must be a positive number"),
            ));
        }
        let m = self.standstill_margin_m;
        if !(m.is_finite() && m >= 0.0) {
            return Err(Error::config(format!("{prefix}.standstill_margin_m"), format!("{m} must be ≥ 0")));
        }
        let p = self.intervention_penalty;
        if !(p.is_finite() && p >= 0.0) {
            return Err(Error::config(format!("{prefix}.intervention_penalty"), format!("{p} must be ≥ 0")));
        }
        Ok(())
    }

    /// The envelope on a road whose decisions last `decision_interval_s` and whose action ±1 means
    /// ±`max_acceleration` m/s², when it is on.
    pub fn envelope(&self, decision_interval_s: f32, max_acceleration: f32) -> Option<Envelope> {
        self.envelope.then(|| Envelope {
            interval_s: decision_interval_s,
            max_acceleration,
            leader_deceleration: self.leader_deceleration_mps2.unwrap_or(max_acceleration),
            margin_m: self.standstill_margin_m,
        })
    }

    /// [`SafetyConfig::envelope`] on `road`.
    pub fn envelope_on(&self, road: &RoadConfig) -> Option<Envelope> {
        self.envelope(road.decision_interval_s, road.max_acceleration)
    }
}

/// The envelope of one road (see the module's docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Envelope {
    /// Decision interval T, s: the reaction time.
    pub interval_s: f32,
    /// The driver's acceleration and braking limit b, m/s² (an action of ±1).
    pub max_acceleration: f32,
    /// Hardest braking assumed of the leader, B, m/s².
    pub leader_deceleration: f32,
    /// Final gap kept, s0, m.
    pub margin_m: f32,
}

impl Envelope {
    /// The largest acceleration (m/s²) for the next decision that keeps `d` safe behind its leader;
    /// `None` without one. Below `−max_acceleration` when the state is already unsafe (−∞ inside the
    /// standstill margin): then braking at the limit is the best there is.
    pub fn safe_acceleration(&self, d: &DriverState) -> Option<f32> {
        let l = d.leaders[0]?;
        let (t, bl) = (self.interval_s, self.leader_deceleration);
        let (v, vl, s) = (d.speed.max(0.0), l.speed.max(0.0), l.gap);
        let be = self.max_acceleration.min(bl);
        let leader_stop = vl * vl / (2.0 * bl);
        let leader_after = if vl >= bl * t { vl * t - 0.5 * bl * t * t } else { leader_stop };
        // After the interval: (v + v′)·T/2 ≤ s + x_l(T).
        let after = 2.0 * (s + leader_after) / t - v;
        // At the end: v′²/(2·b_e) + v′·T/2 + v·T/2 − (s + v_l²/(2B) − s0) ≤ 0, while v′ ≥ 0.
        let stop_room = s + leader_stop - self.margin_m;
        let room = stop_room - 0.5 * v * t;
        let half = 0.5 * be * t;
        let disc = half * half + 2.0 * be * room;
        let end = if disc >= 0.0 { disc.sqrt() - half } else { f32::NEG_INFINITY };
        if end < 0.0 {
            // Only stopping within the interval can do: the deceleration that stops in the room left
            // (and short of where the leader can be after the interval). Already inside the margin:
            // nothing keeps it (−∞; the cap brakes at the limit).
            let room = stop_room.min(s + leader_after);
            return Some(if room > 0.0 { -v * v / (2.0 * room) } else { f32::NEG_INFINITY });
        }
        Some((after.min(end) - v) / t)
    }

    /// The safe acceleration in action units, clamped to [−1, 1]; `None` without a leader.
    #[inline]
    pub fn safe_action(&self, d: &DriverState) -> Option<f32> {
        self.safe_acceleration(d).map(|a| (a / self.max_acceleration).clamp(-1.0, 1.0))
    }

    /// The action `u ∈ [−1, 1]` capped at [`Envelope::safe_action`], and whether the cap bound.
    #[inline]
    pub fn cap(&self, d: &DriverState, u: f32) -> (f32, bool) {
        cap_at(self.safe_action(d), u)
    }
}

/// `u` capped at `safe` (no cap for `None`), and whether the cap bound.
#[inline]
pub fn cap_at(safe: Option<f32>, u: f32) -> (f32, bool) {
    match safe {
        Some(safe) if u > safe => (safe, true),
        _ => (u, false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::{LEADERS, Leader, ZONES};

    fn state(v: f32, gap: f32, vl: f32) -> DriverState {
        DriverState {
            speed: v,
            desired_speed: 36.0,
            risk_threshold: 1.5,
            zone_speeds: [None; ZONES],
            leaders: [Some(Leader { gap, speed: vl }), None],
            speed_limit: 36.11,
        }
    }

    fn on() -> Envelope {
        SafetyConfig { envelope: true, ..Default::default() }.envelope(0.5, 5.0).unwrap()
    }

    #[test]
    fn equal_speeds_bind_below_half_a_second_of_headway_plus_the_margin() {
        let e = on();
        // At equal speeds and B = b, holding the speed is safe exactly when s ≥ v·T + s0.
        for v in [10.0f32, 20.0, 30.0] {
            let s = v * 0.5 + 2.0;
            let a = e.safe_acceleration(&state(v, s, v)).unwrap();
            assert!(a.abs() < 1e-3, "v {v}: {a}");
            assert!(e.safe_acceleration(&state(v, s + 1.0, v)).unwrap() > 0.0);
            assert!(e.safe_acceleration(&state(v, s - 1.0, v)).unwrap() < 0.0);
        }
        // No leader: no cap; a free action below the cap passes untouched.
        let free = DriverState { leaders: [None; LEADERS], ..state(30.0, 1.0, 0.0) };
        assert_eq!(e.safe_acceleration(&free), None);
        assert_eq!(e.cap(&state(30.0, 200.0, 30.0), 0.5), (0.5, false));
        let (u, bound) = e.cap(&state(30.0, 10.0, 0.0), 0.5);
        assert!(bound && u == -1.0, "a stopped car 10 m ahead at 30 m/s: brake fully ({u})");
    }

    #[test]
    fn a_gentler_leader_allows_a_shorter_gap() {
        let hard = on();
        let gentle = Envelope { leader_deceleration: 3.0, ..hard };
        let s = state(30.0, 12.0, 30.0);
        assert!(gentle.safe_acceleration(&s).unwrap() >= hard.safe_acceleration(&s).unwrap());
        // Behind a stopped car a gentler B only makes the driver plan to brake at B itself: more careful
        // (the price of a rule that stays feasible from decision to decision when B < b).
        let stopped = state(20.0, 60.0, 0.0);
        assert!(gentle.safe_acceleration(&stopped).unwrap() < hard.safe_acceleration(&stopped).unwrap());
    }

    #[test]
    fn bad_numbers_name_their_field() {
        let c = SafetyConfig { leader_deceleration_mps2: Some(0.0), ..Default::default() };
        assert!(
            matches!(c.validate("safety"), Err(Error::Config { field, .. }) if field == "safety.leader_deceleration_mps2")
        );
        let c = SafetyConfig { standstill_margin_m: f32::NAN, ..Default::default() };
        assert!(
            matches!(c.validate("safety"), Err(Error::Config { field, .. }) if field == "safety.standstill_margin_m")
        );
        assert!(SafetyConfig::default().envelope(0.5, 5.0).is_some(), "on by default");
        assert!(SafetyConfig { envelope: false, ..Default::default() }.envelope(0.5, 5.0).is_none());
        let c = SafetyConfig { intervention_penalty: -0.1, ..Default::default() };
        assert!(
            matches!(c.validate("safety"), Err(Error::Config { field, .. }) if field == "safety.intervention_penalty")
        );
    }
}
