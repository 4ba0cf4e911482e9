//! What a driver state given from outside may hold, and what an observation can hold.
//!
//! One rule for every door a driver state comes in by: the `Policy` service (`policy/src/service.rs`), the
//! Python extension's `observe()` and `Road.driver_state()`, the fuzz targets. [`DriverState::check`]
//! refuses a value that is not a number or lies outside what the observation can divide by or bound;
//! [`observation_bounds`] gives the range of every feature on one road (for Gymnasium's `Box`, ONNX
//! consumers, tests).

use crate::config::SegmentConfig;
use crate::observation::{DriverState, ITHW_CLIP, ITTC_CLIP, Layout, OBS_DIM, RATE_SCALE};

/// Fastest speed (own, leaders', zones', desired, limit) a driver state may give, m/s (540 km/h).
pub const MAX_SPEED: f32 = 150.0;
/// Slowest speed limit, m/s (the observation divides by it).
pub const MIN_SPEED_LIMIT: f32 = 1.0;
/// Longest gap to a leader, m.
pub const MAX_GAP: f32 = 100_000.0;
/// Largest accepted risk δ.
pub const MAX_RISK_THRESHOLD: f32 = 100.0;

/// A driver-state value refused: which field (`leaders[0].gap`) and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct FieldError {
    /// The field, as a client names it (`speed`, `zone_speeds[2]`, `leaders[1].speed`).
    pub field: String,
    /// What is wrong with its value.
    pub problem: String,
}

fn within(field: impl Fn() -> String, v: f32, lo: f32, hi: f32, lo_open: bool) -> Result<(), FieldError> {
    let ok = v.is_finite() && (if lo_open { v > lo } else { v >= lo }) && v <= hi;
    if ok {
        return Ok(());
    }
    let sign = if lo_open { ">" } else { "≥" };
    Err(FieldError { field: field(), problem: format!("{v} must be a finite number {sign} {lo} and ≤ {hi}") })
}

fn speed(field: impl Fn() -> String, v: f32) -> Result<(), FieldError> {
    within(field, v, 0.0, MAX_SPEED, false)
}

impl DriverState {
    /// Checks every value, in the order a client writes them: the first one out of bounds is the error.
    pub fn check(&self) -> Result<(), FieldError> {
        speed(|| "speed".into(), self.speed)?;
        within(|| "desired_speed".into(), self.desired_speed, 0.0, MAX_SPEED, true)?;
        within(|| "risk_threshold".into(), self.risk_threshold, 0.0, MAX_RISK_THRESHOLD, true)?;
        for (k, z) in self.zone_speeds.iter().enumerate() {
            if let Some(z) = *z {
                speed(|| format!("zone_speeds[{k}]"), z)?;
            }
        }
        for (k, l) in self.leaders.iter().enumerate() {
            if let Some(l) = l {
                within(|| format!("leaders[{k}].gap"), l.gap, 0.0, MAX_GAP, false)?;
                speed(|| format!("leaders[{k}].speed"), l.speed)?;
            }
        }
        within(|| "speed_limit".into(), self.speed_limit, MIN_SPEED_LIMIT, MAX_SPEED, false)
    }
}

/// Lowest and highest value of every observation feature for the drivers of a segment built from `cfg`,
/// in its observation layout: speeds up to the road's top speed over its limit, the risk features within
/// their clips (`ITHW_CLIP`, `ITTC_CLIP`) or rates within `RATE_SCALE`, the motivation ratios within the
/// support of their distributions (widened by 1e-4 for rounding to f32).
pub fn observation_bounds(cfg: &SegmentConfig) -> ([f32; OBS_DIM], [f32; OBS_DIM]) {
    let (r, m) = (&cfg.road, &cfg.motivation);
    let up = |x: f64| (x * (1.0 + 1e-4)) as f32;
    let down = |x: f64| (x * (1.0 - 1e-4)) as f32;
    let speed_hi = up((r.max_speed / r.speed_limit) as f64);
    let zone_hi = up((r.max_speed.max(r.speed_limit) / r.speed_limit) as f64);
    let (f_lo, f_hi) = m.desired_speed_factor.support();
    let (d_lo, d_hi) = m.risk_threshold.support();
    let (risk_lo, risk_hi) = match cfg.observation.layout {
        // ithw, ittc, ithw₂, ittc₂: ithw ≥ 0, ittc either way.
        Layout::Paper | Layout::PaperFloor => {
            ([0.0, -ITTC_CLIP, 0.0, -ITTC_CLIP], [ITHW_CLIP, ITTC_CLIP, ITHW_CLIP, ITTC_CLIP])
        }
        // Rates bounded by RATE_SCALE, the opening share by 1.
        Layout::Monotone => ([0.0; 4], [RATE_SCALE, RATE_SCALE, 1.0, RATE_SCALE]),
    };
    let mut low = [0.0; OBS_DIM];
    let mut high = [speed_hi, zone_hi, zone_hi, zone_hi, zone_hi, 0.0, 0.0, 0.0, 0.0, up(f_hi), up(d_hi)];
    low[5..9].copy_from_slice(&risk_lo);
    high[5..9].copy_from_slice(&risk_hi);
    low[9] = down(f_lo);
    low[10] = down(d_lo);
    (low, high)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::observation::Leader;
    use crate::{Scenario, Segment};

    fn state() -> DriverState {
        DriverState {
            speed: 20.0,
            desired_speed: 30.0,
            risk_threshold: 1.5,
            zone_speeds: [Some(25.0), None, None, None],
            leaders: [Some(Leader { gap: 30.0, speed: 18.0 }), None],
            speed_limit: 36.0,
        }
    }

    #[test]
    fn a_state_out_of_bounds_is_refused_by_its_field() {
        assert_eq!(state().check(), Ok(()));
        let refused = |s: DriverState| s.check().unwrap_err().to_string();
        assert_eq!(
            refused(DriverState { speed: f32::NAN, ..state() }),
            "speed: NaN must be a finite number ≥ 0 and ≤ 150"
        );
        assert_eq!(
            refused(DriverState { desired_speed: 0.0, ..state() }),
            "desired_speed: 0 must be a finite number > 0 and ≤ 150"
        );
        assert_eq!(
            refused(DriverState { zone_speeds: [None, None, Some(-1.0), None], ..state() }),
            "zone_speeds[2]: -1 must be a finite number ≥ 0 and ≤ 150"
        );
        assert_eq!(
            refused(DriverState { leaders: [state().leaders[0], Some(Leader { gap: 1e6, speed: 1.0 })], ..state() }),
            "leaders[1].gap: 1000000 must be a finite number ≥ 0 and ≤ 100000"
        );
        assert_eq!(
            refused(DriverState { speed_limit: 0.5, ..state() }),
            "speed_limit: 0.5 must be a finite number ≥ 1 and ≤ 150"
        );
        // The first field out of bounds is the one named.
        assert!(refused(DriverState { speed: -1.0, risk_threshold: -1.0, ..state() }).starts_with("speed:"));
    }

    #[test]
    fn every_observation_of_every_scenario_lies_within_its_bounds() {
        let mut checked = 0;
        for scenario in Scenario::ALL {
            for layout in Layout::ALL {
                let mut cfg = scenario.config(&SegmentConfig::default(), 12);
                cfg.observation.layout = layout;
                let (low, high) = observation_bounds(&cfg);
                let mut seg = Segment::new(cfg.clone(), 7).unwrap();
                let actions: Vec<f32> = (0..seg.agents()).map(|i| [1.0, -1.0, 0.3][i % 3]).collect();
                for step in 0..2_000 {
                    for &i in seg.active() {
                        let o = seg.observations()[i as usize];
                        checked += 1;
                        for k in 0..OBS_DIM {
                            assert!(
                                (low[k]..=high[k]).contains(&o[k]),
                                "{scenario:?} layout {layout} step {step} agent {i} feature {k}: {} not in [{}, {}]",
                                o[k],
                                low[k],
                                high[k]
                            );
                        }
                    }
                    seg.step(&actions).unwrap();
                }
            }
        }
        assert!(checked > 50_000, "only {checked} observations were checked");
    }
}
