//! The one observation function, evaluated risk and reward.
//!
//! A [`DriverState`] is the physical description of a driver (the content of the wire's `DriverState`):
//! the simulator builds one per vehicle and calls [`observe`], and the policy service calls the same
//! function on what its clients send, so the two can never disagree.
//!
//! The constants here are part of the policy's contract (a trained network expects exactly these
//! features), so they are constants rather than config fields.

/// Floats in an observation.
pub const OBS_DIM: usize = 11;
/// Control zones ahead of the ego vehicle.
pub const ZONES: usize = 4;
/// Leaders observed (the vehicle ahead and the one ahead of it).
pub const LEADERS: usize = 2;
/// Gaps are floored at this many metres before inversion.
pub const GAP_EPSILON_M: f32 = 0.1;
/// Weight of the inverse time to collision in the evaluated risk (Kondoh et al. 2008).
pub const TTC_WEIGHT: f32 = 4.0;
/// Inverse time headways are clipped to `[0, ITHW_CLIP]` in the observation.
pub const ITHW_CLIP: f32 = 5.0;
/// Inverse times to collision are clipped to `[-ITTC_CLIP, ITTC_CLIP]` in the observation.
pub const ITTC_CLIP: f32 = 5.0;
/// In the observation's inverse headway and TTC (features 5–8), a follower slower than this counts as
/// this fast, m/s, so that a standing driver still sees how close its leader is (at v = 0 both would be
/// 0 whatever the gap: a stopped car 1 m ahead looked like an empty road). Risk and reward use the true
/// speed. Layout 2 (docs/ROAD.md); layout 1 had no floor.
pub const FEATURE_SPEED_FLOOR: f32 = 1.0;
/// Version of the observation layout: bumped whenever a feature's meaning changes (`Describe` reports it).
pub const OBSERVATION_LAYOUT: u32 = 2;

/// An observation: see [`FEATURES`] for the layout.
pub type Observation = [f32; OBS_DIM];

/// Name and scaling of every observation feature, in order.
pub const FEATURES: [(&str, &str); OBS_DIM] = [
    ("speed", "speed / speed_limit"),
    ("zone_1_speed", "mean speed in control zone 1 (speed limit when empty) / speed_limit"),
    ("zone_2_speed", "mean speed in control zone 2 (speed limit when empty) / speed_limit"),
    ("zone_3_speed", "mean speed in control zone 3 (speed limit when empty) / speed_limit"),
    ("zone_4_speed", "mean speed in control zone 4 (speed limit when empty) / speed_limit"),
    ("leader_1_ithw", "max(speed, 1) / max(gap_1, 0.1), clipped to [0, 5]; 0 without a leader"),
    ("leader_1_ittc", "(max(speed, 1) - leader_1.speed) / max(gap_1, 0.1), clipped to [-5, 5]; 0 without a leader"),
    ("leader_2_ithw", "max(leader_1.speed, 1) / max(gap_2, 0.1), clipped to [0, 5]; 0 without a second leader"),
    ("leader_2_ittc", "(max(leader_1.speed, 1) - leader_2.speed) / max(gap_2, 0.1), clipped to [-5, 5]; 0 without"),
    ("desired_speed", "desired_speed / speed_limit"),
    ("risk_threshold", "accepted risk delta, as is"),
];

/// A vehicle ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leader {
    /// Bumper-to-bumper gap from the vehicle behind it, m.
    pub gap: f32,
    /// Its speed, m/s.
    pub speed: f32,
}

/// A driver in physical units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverState {
    /// Own speed, m/s.
    pub speed: f32,
    /// Desired speed v*, m/s.
    pub desired_speed: f32,
    /// Accepted risk δ.
    pub risk_threshold: f32,
    /// Mean speed per control zone, nearest first; `None` for an empty zone.
    pub zone_speeds: [Option<f32>; ZONES],
    /// `leaders[0]`: the vehicle ahead (gap from the ego); `leaders[1]`: the one ahead of it (gap from
    /// leader 1). Leader 2 is ignored without leader 1.
    pub leaders: [Option<Leader>; LEADERS],
    /// Speed limit, m/s.
    pub speed_limit: f32,
}

/// Risk terms of a follower towards its leader.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Risk {
    /// Inverse time headway `v / max(s, ε)`, 1/s.
    pub ithw: f32,
    /// Signed inverse time to collision `(v − v_leader) / max(s, ε)`, 1/s.
    pub ittc: f32,
    /// Evaluated risk `ithw + 4·max(ittc, 0)`.
    pub evaluated: f32,
}

/// Risk of a follower at `speed` behind `leader`.
#[inline]
pub fn risk(speed: f32, leader: Leader) -> Risk {
    let s = leader.gap.max(GAP_EPSILON_M);
    let ithw = speed / s;
    let ittc = (speed - leader.speed) / s;
    Risk { ithw, ittc, evaluated: ithw + TTC_WEIGHT * ittc.max(0.0) }
}

impl DriverState {
    /// The ego's risk towards leader 1, if there is one.
    #[inline]
    pub fn risk(&self) -> Option<Risk> {
        self.leaders[0].map(|l| risk(self.speed, l))
    }

    /// The reward of this state (see [`reward`]).
    #[inline]
    pub fn reward(&self) -> f32 {
        reward(self.speed, self.desired_speed, self.risk_threshold, self.risk().map(|r| r.evaluated))
    }
}

/// `r = clamp(R_velocity + R_safe, −1, 1)` with `R_velocity = (min(v, v*) / max(v, v*))²` and
/// `R_safe = δ − ER` when `ER > δ`, else 0 (no leader: no risk term).
#[inline]
pub fn reward(speed: f32, desired_speed: f32, risk_threshold: f32, evaluated_risk: Option<f32>) -> f32 {
    let hi = speed.max(desired_speed);
    let ratio = if hi > 0.0 { speed.min(desired_speed) / hi } else { 1.0 };
    let r_velocity = ratio * ratio;
    let r_safe = match evaluated_risk {
        Some(er) if er > risk_threshold => risk_threshold - er,
        _ => 0.0,
    };
    (r_velocity + r_safe).clamp(-1.0, 1.0)
}

/// The 11-float observation of a driver (layout in [`FEATURES`]).
#[inline]
pub fn observe(d: &DriverState) -> Observation {
    let inv_limit = 1.0 / d.speed_limit;
    let mut o = [0.0; OBS_DIM];
    o[0] = d.speed * inv_limit;
    for (k, z) in d.zone_speeds.iter().enumerate() {
        o[1 + k] = z.unwrap_or(d.speed_limit) * inv_limit;
    }
    if let Some(l1) = d.leaders[0] {
        let r = risk(d.speed.max(FEATURE_SPEED_FLOOR), l1);
        o[5] = r.ithw.clamp(0.0, ITHW_CLIP);
        o[6] = r.ittc.clamp(-ITTC_CLIP, ITTC_CLIP);
        if let Some(l2) = d.leaders[1] {
            let r = risk(l1.speed.max(FEATURE_SPEED_FLOOR), l2);
            o[7] = r.ithw.clamp(0.0, ITHW_CLIP);
            o[8] = r.ittc.clamp(-ITTC_CLIP, ITTC_CLIP);
        }
    }
    o[9] = d.desired_speed * inv_limit;
    o[10] = d.risk_threshold;
    o
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-5
    }

    #[test]
    fn evaluated_risk_and_reward_by_hand() {
        // Ego 30 m/s, leader 20 m ahead at 25 m/s: ithw 1.5, ittc 0.25, ER 1.5 + 4 × 0.25 = 2.5.
        let r = risk(30.0, Leader { gap: 20.0, speed: 25.0 });
        assert!(close(r.ithw, 1.5) && close(r.ittc, 0.25) && close(r.evaluated, 2.5), "{r:?}");
        // δ = 1.5, v* = 30: r = 1 + (1.5 − 2.5) = 0.
        assert!(close(reward(30.0, 30.0, 1.5, Some(r.evaluated)), 0.0));
        // Below its threshold, only the velocity term: (27/30)² = 0.81.
        assert!(close(reward(27.0, 30.0, 3.0, Some(2.5)), 0.81));
        // Faster than desired is penalised symmetrically: (30/33)².
        assert!(close(reward(33.0, 30.0, 1.5, None), (30.0f32 / 33.0).powi(2)));
        // An opening gap has no TTC term.
        let r = risk(20.0, Leader { gap: 40.0, speed: 25.0 });
        assert!(close(r.evaluated, 0.5) && close(r.ittc, -0.125));
        // Rewards are clamped to [−1, 1].
        assert_eq!(reward(30.0, 30.0, 1.0, Some(10.0)), -1.0);
        // A tiny gap is floored at ε.
        let r = risk(1.0, Leader { gap: 0.0, speed: 1.0 });
        assert!(close(r.ithw, 10.0));
    }

    #[test]
    fn observation_of_a_known_state() {
        let d = DriverState {
            speed: 30.0,
            desired_speed: 36.0,
            risk_threshold: 1.7,
            zone_speeds: [Some(25.0), None, Some(31.0), None],
            leaders: [Some(Leader { gap: 20.0, speed: 25.0 }), Some(Leader { gap: 50.0, speed: 30.0 })],
            speed_limit: 36.0,
        };
        let o = observe(&d);
        let want = [30.0 / 36.0, 25.0 / 36.0, 1.0, 31.0 / 36.0, 1.0, 1.5, 0.25, 0.5, -0.1, 1.0, 1.7];
        for k in 0..OBS_DIM {
            assert!(close(o[k], want[k]), "feature {k} ({}): {} vs {}", FEATURES[k].0, o[k], want[k]);
        }
        // Clipping, and no leader 2 without leader 1.
        let d2 = DriverState { leaders: [Some(Leader { gap: 1.0, speed: 0.0 }), None], ..d };
        let o2 = observe(&d2);
        assert_eq!((o2[5], o2[6], o2[7], o2[8]), (5.0, 5.0, 0.0, 0.0));
        let d3 = DriverState { leaders: [None, Some(Leader { gap: 1.0, speed: 0.0 })], ..d };
        assert_eq!(&observe(&d3)[5..9], &[0.0; 4]);
        // A standing driver still sees its leader's gap (the 1 m/s floor): 1/2 and (1 − 0)/2.
        let d4 = DriverState { speed: 0.0, leaders: [Some(Leader { gap: 2.0, speed: 0.0 }), None], ..d };
        assert_eq!((observe(&d4)[5], observe(&d4)[6]), (0.5, 0.5));
        assert_eq!(d4.risk().unwrap().evaluated, 0.0, "the risk uses the true speed");
    }
}
