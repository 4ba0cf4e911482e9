//! The one observation function, evaluated risk and reward.
//!
//! A [`DriverState`] is the physical description of a driver (the content of the wire's `DriverState`):
//! the simulator builds one per vehicle and calls [`observe`], and the policy service calls the same
//! function on what its clients send, so the two can never disagree.
//!
//! Three observation [`Layout`]s exist, all 11 floats (docs/ROAD.md, "Observation"):
//! - **1**: the paper's features (inverse headway and signed inverse TTC to the two leaders, clipped);
//! - **2**: layout 1 with a 1 m/s speed floor in features 5–8, so that a standing driver sees its leader
//!   (the `paper` profile);
//! - **3** (the default): every feature that depends on a gap or a leader's speed is monotone in it
//!   ([`Layout::monotone_signs`]), and the zone speeds leave the explicit leaders out and blend smoothly
//!   ([`zone_speeds`]), so that a monotone actor is monotone in the physical state.
//!
//! The constants here are part of the policy's contract (a trained network expects exactly these
//! features), so they are constants rather than config fields.

use serde::{Deserialize, Serialize};
use std::fmt;

/// Floats in an observation (every layout).
pub const OBS_DIM: usize = 11;
/// Control zones ahead of the ego vehicle.
pub const ZONES: usize = 4;
/// Leaders observed (the vehicle ahead and the one ahead of it).
pub const LEADERS: usize = 2;
/// Gaps are floored at this many metres before inversion.
pub const GAP_EPSILON_M: f32 = 0.1;
/// Weight of the inverse time to collision in the evaluated risk (Kondoh et al. 2008).
pub const TTC_WEIGHT: f32 = 4.0;
/// Layouts 1–2: inverse time headways are clipped to `[0, ITHW_CLIP]`.
pub const ITHW_CLIP: f32 = 5.0;
/// Layouts 1–2: inverse times to collision are clipped to `[-ITTC_CLIP, ITTC_CLIP]`.
pub const ITTC_CLIP: f32 = 5.0;
/// Layouts 2–3: in the features built from a follower's speed over a gap, a follower slower than this
/// counts as this fast, m/s, so that a standing driver still sees how close its leader is (at v = 0
/// `v/s` is 0 whatever the gap: a stopped car 1 m ahead looked like an empty road). Risk and reward use
/// the true speed.
pub const FEATURE_SPEED_FLOOR: f32 = 1.0;
/// Layout 3: rates over a gap (1/s) pass through `x / (1 + x / RATE_SCALE)`: strictly increasing and
/// bounded by `RATE_SCALE`, with no flat region (layouts 1–2 clip at 5, which is flat for every gap below
/// v/5, exactly where danger is greatest).
pub const RATE_SCALE: f32 = 5.0;
/// The default observation layout: what a new run trains on.
pub const OBSERVATION_LAYOUT: u32 = Layout::DEFAULT.number();

/// An observation: see [`Layout::features`] for what each float means.
pub type Observation = [f32; OBS_DIM];

/// A feature table: name and scaling of every observation float, in order.
pub type Features = [(&'static str, &'static str); OBS_DIM];

/// Features of layouts 1 and 2 (2 adds the speed floor, as its scalings say).
const PAPER_FEATURES: [Features; 2] = [
    [
        ("speed", "speed / speed_limit"),
        ("zone_1_speed", "mean speed in control zone 1 (speed limit when empty) / speed_limit"),
        ("zone_2_speed", "mean speed in control zone 2 (speed limit when empty) / speed_limit"),
        ("zone_3_speed", "mean speed in control zone 3 (speed limit when empty) / speed_limit"),
        ("zone_4_speed", "mean speed in control zone 4 (speed limit when empty) / speed_limit"),
        ("leader_1_ithw", "speed / max(gap_1, 0.1), clipped to [0, 5]; 0 without a leader"),
        ("leader_1_ittc", "(speed - leader_1.speed) / max(gap_1, 0.1), clipped to [-5, 5]; 0 without a leader"),
        ("leader_2_ithw", "leader_1.speed / max(gap_2, 0.1), clipped to [0, 5]; 0 without a second leader"),
        ("leader_2_ittc", "(leader_1.speed - leader_2.speed) / max(gap_2, 0.1), clipped to [-5, 5]; 0 without"),
        ("desired_speed", "desired_speed / speed_limit"),
        ("risk_threshold", "accepted risk delta, as is"),
    ],
    [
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
    ],
];

/// Features of layout 3; `sq(x) = x / (1 + x / 5)`.
const MONOTONE_FEATURES: Features = [
    ("speed", "speed / speed_limit"),
    (
        "zone_1_speed",
        "zone 1's speed, the two leaders left out, blended smoothly (speed limit when empty) / speed_limit",
    ),
    (
        "zone_2_speed",
        "zone 2's speed, the two leaders left out, blended smoothly (speed limit when empty) / speed_limit",
    ),
    (
        "zone_3_speed",
        "zone 3's speed, the two leaders left out, blended smoothly (speed limit when empty) / speed_limit",
    ),
    (
        "zone_4_speed",
        "zone 4's speed, the two leaders left out, blended smoothly (speed limit when empty) / speed_limit",
    ),
    ("leader_1_proximity", "sq(max(speed, 1) / max(gap_1, 0.1)); 0 without a leader"),
    ("leader_1_closing", "sq(max(speed - leader_1.speed, 0) / max(gap_1, 0.1)); 0 without a leader"),
    (
        "leader_1_opening",
        "min(max(leader_1.speed - speed, 0) / speed_limit, 1); without a leader max(speed_limit - speed, 0) / speed_limit",
    ),
    ("leader_2_risk", "sq((max(speed, 1) + 4 max(speed - leader_2.speed, 0)) / max(gap_1 + gap_2, 0.1)); 0 without"),
    ("desired_speed", "desired_speed / speed_limit"),
    ("risk_threshold", "accepted risk delta, as is"),
];

/// How a [`DriverState`] becomes an observation; its number is what `Describe` reports and what policy
/// files record (`[observation] layout = N`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "u32", into = "u32")]
pub enum Layout {
    /// 1: the paper's 11 features.
    Paper,
    /// 2: the paper's features with the 1 m/s speed floor (the `paper` profile).
    PaperFloor,
    /// 3: features monotone in every gap and leader speed, zones without the explicit leaders.
    Monotone,
}

impl Layout {
    /// The layout a new run trains on.
    pub const DEFAULT: Layout = Layout::Monotone;
    /// Every layout.
    pub const ALL: [Layout; 3] = [Layout::Paper, Layout::PaperFloor, Layout::Monotone];

    /// Its number.
    pub const fn number(self) -> u32 {
        match self {
            Layout::Paper => 1,
            Layout::PaperFloor => 2,
            Layout::Monotone => 3,
        }
    }

    /// Name and scaling of every feature, in order.
    pub fn features(self) -> &'static Features {
        match self {
            Layout::Paper => &PAPER_FEATURES[0],
            Layout::PaperFloor => &PAPER_FEATURES[1],
            Layout::Monotone => &MONOTONE_FEATURES,
        }
    }

    /// How each feature moves the acceleration a rational driver chooses, everything else fixed: `1` never
    /// lowers it as the feature grows, `-1` never raises it. From Wilson & Ward 2011's rational driving
    /// constraints (a longer gap or a faster leader never lowers it, a higher own speed never raises it)
    /// for every feature built from the gaps and speeds, and for the motivations the same reading of the
    /// reward: a higher desired speed or accepted risk never makes a driver accelerate less. Only layout 3
    /// has such signs: in layouts 1–2 the signed inverse TTC gets *more negative* as the gap shrinks behind
    /// a leader that pulls away, and the clipped headway is flat below v/5. A monotone actor constrains
    /// each feature to its sign or leaves it free (`network.monotone_inputs`).
    pub fn monotone_signs(self) -> Option<[i8; OBS_DIM]> {
        match self {
            Layout::Monotone => Some([-1, 1, 1, 1, 1, -1, -1, 1, -1, 1, 1]),
            Layout::Paper | Layout::PaperFloor => None,
        }
    }

    /// The observation of `d` in this layout.
    #[inline]
    pub fn observe(self, d: &DriverState) -> Observation {
        match self {
            Layout::Paper => observe_paper(d, 0.0),
            Layout::PaperFloor => observe_paper(d, FEATURE_SPEED_FLOOR),
            Layout::Monotone => observe_monotone(d),
        }
    }
}

impl Default for Layout {
    fn default() -> Self {
        Layout::DEFAULT
    }
}

impl From<Layout> for u32 {
    fn from(l: Layout) -> u32 {
        l.number()
    }
}

impl TryFrom<u32> for Layout {
    type Error = String;

    fn try_from(n: u32) -> Result<Self, String> {
        Layout::ALL
            .into_iter()
            .find(|l| l.number() == n)
            .ok_or_else(|| format!("unknown observation layout {n} (1, 2 or 3)"))
    }
}

impl fmt::Display for Layout {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.number())
    }
}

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

/// The observation of `d` in `layout` (see [`Layout::features`]).
#[inline]
pub fn observe(d: &DriverState, layout: Layout) -> Observation {
    layout.observe(d)
}

/// Layouts 1 and 2: the paper's features, the follower's speed floored at `floor` in features 5–8.
#[inline]
fn observe_paper(d: &DriverState, floor: f32) -> Observation {
    let inv_limit = 1.0 / d.speed_limit;
    let mut o = [0.0; OBS_DIM];
    o[0] = d.speed * inv_limit;
    for (k, z) in d.zone_speeds.iter().enumerate() {
        o[1 + k] = z.unwrap_or(d.speed_limit) * inv_limit;
    }
    if let Some(l1) = d.leaders[0] {
        let r = risk(d.speed.max(floor), l1);
        o[5] = r.ithw.clamp(0.0, ITHW_CLIP);
        o[6] = r.ittc.clamp(-ITTC_CLIP, ITTC_CLIP);
        if let Some(l2) = d.leaders[1] {
            let r = risk(l1.speed.max(floor), l2);
            o[7] = r.ithw.clamp(0.0, ITHW_CLIP);
            o[8] = r.ittc.clamp(-ITTC_CLIP, ITTC_CLIP);
        }
    }
    o[9] = d.desired_speed * inv_limit;
    o[10] = d.risk_threshold;
    o
}

/// `x / (1 + x / RATE_SCALE)`: increasing, bounded, no flat region.
#[inline]
fn rate(x: f32) -> f32 {
    x / (1.0 + x / RATE_SCALE)
}

/// Layout 3. With everything else fixed, a longer gap (to either leader) or a faster leader moves every
/// gap or leader feature in the direction [`Layout::monotone_signs`] calls "never lowers the
/// acceleration", and a higher own speed moves every feature it enters (0, 5–8) the other way; the zone
/// speeds depend on neither (they leave the explicit leaders out and have fixed widths).
#[inline]
fn observe_monotone(d: &DriverState) -> Observation {
    let (v, limit) = (d.speed, d.speed_limit);
    let inv_limit = 1.0 / limit;
    let floored = v.max(FEATURE_SPEED_FLOOR);
    let mut o = [0.0; OBS_DIM];
    o[0] = v * inv_limit;
    for (k, z) in d.zone_speeds.iter().enumerate() {
        o[1 + k] = z.unwrap_or(limit) * inv_limit;
    }
    match d.leaders[0] {
        Some(l1) => {
            let s1 = l1.gap.max(GAP_EPSILON_M);
            o[5] = rate(floored / s1);
            o[6] = rate((v - l1.speed).max(0.0) / s1);
            o[7] = ((l1.speed - v).max(0.0) * inv_limit).min(1.0);
            if let Some(l2) = d.leaders[1] {
                let s = (l1.gap + l2.gap).max(GAP_EPSILON_M);
                o[8] = rate((floored + TTC_WEIGHT * (v - l2.speed).max(0.0)) / s);
            }
        }
        // As a leader infinitely far ahead at the speed limit.
        None => o[7] = ((limit - v).max(0.0) * inv_limit).min(1.0),
    }
    o[9] = d.desired_speed * inv_limit;
    o[10] = d.risk_threshold;
    o
}

/// How a road draws its control zones (the `road` section's zone fields and speed limit).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ZoneGeometry {
    /// Zone width is `max(v × headway_s, min_width_m)` (layouts 1–2: v the driver's speed; layout 3: the
    /// speed limit, so that widths do not move with the driver's own speed).
    pub headway_s: f32,
    /// Smallest zone width, m.
    pub min_width_m: f32,
    /// Speed limit, m/s (layout 3: what an empty share of a zone counts as).
    pub speed_limit: f32,
}

/// The control zones' speeds of a driver at `speed`, from the vehicles ahead as `(distance from the
/// driver's front to the vehicle's rear m, speed m/s)`, nearest first, the explicit leaders included.
/// `None`: an empty zone (the observation counts it at the speed limit).
///
/// - Layouts 1–2 (ArchiSim, the paper): four contiguous zones of width `max(v × 1.5 s, 10 m)`; a vehicle
///   belongs to the zone its rear is in; a zone's speed is the mean of its vehicles'.
/// - Layout 3: the first [`LEADERS`] vehicles are left out (the leader features describe them), widths
///   are `max(limit × 1.5 s, 10 m)`, and a vehicle's weight moves linearly between the centres of two
///   neighbouring zones (fading out over the last half-zone), so no zone speed jumps as a vehicle crosses
///   a boundary: zone k's speed is `(Σ w·v + max(1 − Σ w, 0)·limit) / max(Σ w, 1)`, non-decreasing in
///   every vehicle's speed.
pub fn zone_speeds(
    layout: Layout,
    geometry: ZoneGeometry,
    speed: f32,
    ahead: impl IntoIterator<Item = (f32, f32)>,
) -> [Option<f32>; ZONES] {
    let mut zones = [None; ZONES];
    match layout {
        Layout::Paper | Layout::PaperFloor => {
            let inv_width = 1.0 / (speed * geometry.headway_s).max(geometry.min_width_m);
            let mut sum = [0.0f32; ZONES];
            let mut count = [0u32; ZONES];
            for (d, v) in ahead {
                let z = (d.max(0.0) * inv_width) as usize;
                if z >= ZONES {
                    break;
                }
                sum[z] += v;
                count[z] += 1;
            }
            for z in 0..ZONES {
                if count[z] > 0 {
                    zones[z] = Some(sum[z] / count[z] as f32);
                }
            }
        }
        Layout::Monotone => {
            let limit = geometry.speed_limit;
            let inv_width = 1.0 / (limit * geometry.headway_s).max(geometry.min_width_m);
            let mut weight = [0.0f32; ZONES];
            let mut sum = [0.0f32; ZONES];
            for (d, v) in ahead.into_iter().skip(LEADERS) {
                // Position in zone-centre units: zone k's centre is at k.
                let p = (d.max(0.0) * inv_width - 0.5).max(0.0);
                if p >= ZONES as f32 {
                    break;
                }
                let k = p as usize;
                let f = p - k as f32;
                weight[k] += 1.0 - f;
                sum[k] += (1.0 - f) * v;
                if k + 1 < ZONES {
                    weight[k + 1] += f;
                    sum[k + 1] += f * v;
                }
            }
            for z in 0..ZONES {
                if weight[z] > 0.0 {
                    zones[z] = Some((sum[z] + (1.0 - weight[z]).max(0.0) * limit) / weight[z].max(1.0));
                }
            }
        }
    }
    zones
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
        let o = observe(&d, Layout::PaperFloor);
        let want = [30.0 / 36.0, 25.0 / 36.0, 1.0, 31.0 / 36.0, 1.0, 1.5, 0.25, 0.5, -0.1, 1.0, 1.7];
        for k in 0..OBS_DIM {
            let name = Layout::PaperFloor.features()[k].0;
            assert!(close(o[k], want[k]), "feature {k} ({name}): {} vs {}", o[k], want[k]);
        }
        assert_eq!(observe(&d, Layout::Paper), o, "layouts 1 and 2 agree above 1 m/s");
        // Clipping, and no leader 2 without leader 1.
        let d2 = DriverState { leaders: [Some(Leader { gap: 1.0, speed: 0.0 }), None], ..d };
        let o2 = observe(&d2, Layout::PaperFloor);
        assert_eq!((o2[5], o2[6], o2[7], o2[8]), (5.0, 5.0, 0.0, 0.0));
        let d3 = DriverState { leaders: [None, Some(Leader { gap: 1.0, speed: 0.0 })], ..d };
        assert_eq!(&observe(&d3, Layout::PaperFloor)[5..9], &[0.0; 4]);
        // A standing driver still sees its leader's gap (the 1 m/s floor): 1/2 and (1 − 0)/2.
        let d4 = DriverState { speed: 0.0, leaders: [Some(Leader { gap: 2.0, speed: 0.0 }), None], ..d };
        assert_eq!((observe(&d4, Layout::PaperFloor)[5], observe(&d4, Layout::PaperFloor)[6]), (0.5, 0.5));
        assert_eq!((observe(&d4, Layout::Paper)[5], observe(&d4, Layout::Paper)[6]), (0.0, 0.0), "layout 1: no floor");
        assert_eq!(d4.risk().unwrap().evaluated, 0.0, "the risk uses the true speed");
    }

    #[test]
    fn monotone_layout_by_hand() {
        let d = DriverState {
            speed: 30.0,
            desired_speed: 36.0,
            risk_threshold: 1.7,
            zone_speeds: [Some(25.0), None, Some(31.0), None],
            leaders: [Some(Leader { gap: 20.0, speed: 25.0 }), Some(Leader { gap: 50.0, speed: 10.0 })],
            speed_limit: 36.0,
        };
        let o = observe(&d, Layout::Monotone);
        let sq = |x: f32| x / (1.0 + x / 5.0);
        // proximity 30/20, closing 5/20, opening 0, leader 2: (30 + 4·20)/70.
        let want =
            [30.0 / 36.0, 25.0 / 36.0, 1.0, 31.0 / 36.0, 1.0, sq(1.5), sq(0.25), 0.0, sq(110.0 / 70.0), 1.0, 1.7];
        for k in 0..OBS_DIM {
            let name = Layout::Monotone.features()[k].0;
            assert!(close(o[k], want[k]), "feature {k} ({name}): {} vs {}", o[k], want[k]);
        }
        // A leader pulling away: no closing, an opening of (40 − 30)/36; none: as a leader at the limit.
        let away = DriverState { leaders: [Some(Leader { gap: 20.0, speed: 40.0 }), None], ..d };
        let o = observe(&away, Layout::Monotone);
        assert!(close(o[6], 0.0) && close(o[7], 10.0 / 36.0) && o[8] == 0.0, "{o:?}");
        let free = DriverState { leaders: [None; LEADERS], ..d };
        let o = observe(&free, Layout::Monotone);
        assert!(o[5] == 0.0 && o[6] == 0.0 && close(o[7], 6.0 / 36.0) && o[8] == 0.0, "{o:?}");
        // Standing 2 m behind a stopped car: the floor shows the gap, and nothing is clipped flat.
        // (Plain functions: closures with struct-update syntax here crash rustc 1.95's borrow checker.)
        fn behind_stopped(mut d: DriverState, speed: f32, gap: f32) -> Observation {
            d.speed = speed;
            d.leaders = [Some(Leader { gap, speed: 0.0 }), None];
            observe(&d, Layout::Monotone)
        }
        let near = |gap: f32| behind_stopped(d, 0.0, gap)[5];
        assert!(near(0.5) > near(1.0) && near(1.0) > near(2.0) && near(2.0) > 0.0);
        let fast = |gap: f32| behind_stopped(d, 30.0, gap);
        assert!(fast(1.0)[5] > fast(3.0)[5] && fast(3.0)[5] > fast(6.0)[5], "layout 2 is flat at 5 below v/5 = 6 m");
        assert!(fast(1.0)[6] > fast(3.0)[6] && fast(0.01)[5] <= RATE_SCALE);
    }

    /// The sign table's promise, feature by feature, over a grid of physical states.
    #[test]
    fn monotone_layout_moves_every_feature_the_way_its_sign_says() {
        let signs = Layout::Monotone.monotone_signs().unwrap();
        let speeds = [0.0f32, 0.5, 3.0, 12.0, 25.0, 30.0, 36.0, 45.0];
        let gaps = [0.0f32, 0.05, 0.5, 2.0, 7.0, 20.0, 60.0, 300.0];
        let mut checked = 0;
        for &v in &speeds {
            for &vl in &speeds {
                for &g in &gaps {
                    for &(g2, v2) in &[(10.0f32, 0.0f32), (40.0, 30.0), (5.0, 45.0)] {
                        let base = DriverState {
                            speed: v,
                            desired_speed: 33.0,
                            risk_threshold: 1.5,
                            zone_speeds: [Some(20.0), None, Some(30.0), None],
                            leaders: [Some(Leader { gap: g, speed: vl }), Some(Leader { gap: g2, speed: v2 })],
                            speed_limit: 36.11,
                        };
                        let o = observe(&base, Layout::Monotone);
                        // "safer" moves: a longer gap (either leader), a faster leader (either), a lower own speed.
                        let l = |k: usize| base.leaders[k].unwrap();
                        let safer = [
                            DriverState { leaders: [Some(Leader { gap: g + 1.0, ..l(0) }), base.leaders[1]], ..base },
                            DriverState {
                                leaders: [Some(Leader { speed: vl + 1.0, ..l(0) }), base.leaders[1]],
                                ..base
                            },
                            DriverState { leaders: [base.leaders[0], Some(Leader { gap: g2 + 1.0, ..l(1) })], ..base },
                            DriverState {
                                leaders: [base.leaders[0], Some(Leader { speed: v2 + 1.0, ..l(1) })],
                                ..base
                            },
                            DriverState { speed: (v - 0.5).max(0.0), ..base },
                        ];
                        for s in &safer {
                            let o2 = observe(s, Layout::Monotone);
                            for k in 0..OBS_DIM {
                                let moved = o2[k] - o[k];
                                if k >= 9 {
                                    assert_eq!(moved, 0.0, "motivation {k} moved");
                                } else if signs[k] == 1 {
                                    assert!(moved >= 0.0, "feature {k} fell: {s:?}");
                                } else {
                                    assert!(moved <= 0.0, "feature {k} rose: {s:?}");
                                }
                            }
                            checked += 1;
                        }
                    }
                }
            }
        }
        assert_eq!(checked, 8 * 8 * 8 * 3 * 5);
    }

    #[test]
    fn zone_speeds_by_layout() {
        let g = ZoneGeometry { headway_s: 1.5, min_width_m: 10.0, speed_limit: 36.0 };
        // Layouts 1–2 at 20 m/s: zones 30 m wide; the leaders count.
        let ahead = [(10.0, 15.0), (65.0, 25.0), (70.0, 35.0)];
        assert_eq!(zone_speeds(Layout::PaperFloor, g, 20.0, ahead), [Some(15.0), None, Some(30.0), None]);
        // Layout 3: 54 m zones whatever the own speed, the first two vehicles left out.
        let z = |speed: f32, ahead: &[(f32, f32)]| zone_speeds(Layout::Monotone, g, speed, ahead.iter().copied());
        assert_eq!(z(20.0, &ahead[..2]), [None; ZONES], "only the explicit leaders ahead");
        assert_eq!(z(20.0, &ahead), z(35.0, &ahead), "widths do not follow the own speed");
        // The third vehicle at 27 m (zone 1's centre): all its weight in zone 1.
        let one = z(0.0, &[(1.0, 0.0), (2.0, 0.0), (27.0, 18.0)]);
        assert_eq!(one, [Some(18.0), None, None, None]);
        // Halfway between the centres of zones 1 and 2: half each, blended with the limit.
        let half = z(0.0, &[(1.0, 0.0), (2.0, 0.0), (54.0, 18.0)]);
        assert!(close(half[0].unwrap(), 27.0) && close(half[1].unwrap(), 27.0) && half[2].is_none(), "{half:?}");
        // Moving a vehicle 1 cm never jumps a zone speed by more than a few cm/s.
        let mut last = z(0.0, &[(1.0, 0.0), (2.0, 0.0), (0.0, 10.0)]);
        for step in 1..30_000 {
            let d = step as f32 * 0.01;
            let now = z(0.0, &[(1.0, 0.0), (2.0, 0.0), (d, 10.0)]);
            for k in 0..ZONES {
                let (a, b) = (last[k].unwrap_or(36.0), now[k].unwrap_or(36.0));
                assert!((a - b).abs() < 0.01, "zone {k} jumped from {a} to {b} at {d} m");
            }
            last = now;
        }
        assert_eq!(last, [None; ZONES], "faded out beyond 4.5 zones");
    }

    #[test]
    fn layouts_parse_by_number() {
        for l in Layout::ALL {
            assert_eq!(Layout::try_from(l.number()), Ok(l));
            assert_eq!(l.features().len(), OBS_DIM);
        }
        assert!(Layout::try_from(4).unwrap_err().contains('4'));
        assert_eq!(OBSERVATION_LAYOUT, 3);
    }
}
