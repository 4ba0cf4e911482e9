//! String stability: a platoon's head drives a sinusoidal speed disturbance and every follower's speed
//! deviation is compared with its predecessor's (the L2 norm over the disturbance and its aftermath).
//! A deviation is the difference from the same platoon driven without the disturbance (the drivers are
//! deterministic), so that only the response to the disturbance is measured.

use crate::drive::{decisions, drive, layout_of};
use crate::error::{Error, Result};
use crate::stats::l2;
use genepi_actor::Driver;
use genepi_sim::{Disturbance, Lane, MotivationConfig, PlatoonConfig, RoadConfig};
use serde::{Deserialize, Serialize};

/// How string stability is measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StringConfig {
    /// Followers behind the head.
    pub followers: usize,
    /// The head's base speed, m/s.
    pub base_speed: f32,
    /// Followers start this far behind their leader, m (the warm-up lets them settle at their own gap).
    pub initial_gap_m: f32,
    /// Seconds at the base speed before the disturbance.
    pub warmup_s: f32,
    /// Periods of the disturbance.
    pub periods: f32,
    /// Seconds measured after the disturbance ends (its wave reaches the tail).
    pub settle_s: f32,
    /// Disturbance amplitudes, m/s.
    pub amplitudes: Vec<f32>,
    /// Disturbance frequencies, Hz. Car-following instabilities live at low frequencies (IDM's below
    /// ~0.04 Hz, `theory::amplification`), so the default band starts below the 0.05–0.5 Hz of
    /// driving-simulator studies.
    pub frequencies_hz: Vec<f32>,
}

impl Default for StringConfig {
    fn default() -> Self {
        Self {
            followers: 10,
            base_speed: 20.0,
            initial_gap_m: 40.0,
            warmup_s: 300.0,
            periods: 1.0,
            settle_s: 120.0,
            amplitudes: vec![2.0, 5.0],
            frequencies_hz: vec![0.01, 0.02, 0.05, 0.1, 0.2, 0.5],
        }
    }
}

impl StringConfig {
    /// Refuses settings that measure nothing, naming the field.
    pub fn validate(&self) -> Result<()> {
        if self.amplitudes.is_empty() || self.amplitudes.iter().any(|a| !(a.is_finite() && *a > 0.0)) {
            return Err(Error::config("string.amplitudes", "needs at least one, each a positive number"));
        }
        if self.frequencies_hz.is_empty() || self.frequencies_hz.iter().any(|f| !(f.is_finite() && *f > 0.0)) {
            return Err(Error::config("string.frequencies_hz", "needs at least one, each a positive number"));
        }
        for (field, v) in [("string.warmup_s", self.warmup_s), ("string.settle_s", self.settle_s)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(field, format!("{v} must be a positive number")));
            }
        }
        Ok(())
    }

    /// The platoon of one disturbance.
    pub fn platoon(&self, amplitude: f32, frequency_hz: f32) -> PlatoonConfig {
        PlatoonConfig {
            followers: self.followers,
            base_speed: self.base_speed,
            initial_gap_m: self.initial_gap_m,
            disturbance: Some(Disturbance { amplitude, frequency_hz, periods: self.periods, start_s: self.warmup_s }),
        }
    }
}

/// The reading of one disturbance.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StringCell {
    /// Amplitude, m/s.
    pub amplitude: f32,
    /// Frequency, Hz.
    pub frequency_hz: f32,
    /// The head's peak acceleration, m/s² (above the road's limit the followers cannot follow it exactly).
    pub head_peak_acceleration: f32,
    /// Per follower, front first: the L2 norm of its speed deviation over that of the vehicle ahead.
    pub ratios: Vec<f32>,
    /// The last follower's norm over the head's.
    pub head_to_tail: f32,
    /// The largest ratio of a follower whose predecessor still deviates by at least 1 % of the head's
    /// norm ([`DEAD_SHARE`]).
    pub max_ratio: f32,
    /// Every ratio ≤ 1.
    pub stable: bool,
    /// Collisions in the platoon.
    pub collisions: u64,
    /// Smallest gap of any follower during the measurement, m.
    pub min_gap_m: f32,
    /// Over the measurement, max − min of the followers' speeds in the same platoon without the
    /// disturbance, m/s: 0 for drivers that hold the head's speed; more for drivers still settling or
    /// oscillating of their own accord (deviations are measured against that run, so this motion is
    /// not counted as a response).
    pub undisturbed_speed_range: f32,
}

/// Below this share of the head's norm a predecessor's deviation has died out: the ratio behind it is
/// left out of [`StringCell::max_ratio`].
pub const DEAD_SHARE: f32 = 0.01;

/// The string-stability reading of `driver` for every amplitude × frequency of `cfg`, followers' motivations
/// from `motivation` (the same draws for every cell, from `seed`).
pub fn string_stability(
    driver: &mut dyn Driver,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    cfg: &StringConfig,
    seed: u64,
) -> Result<Vec<StringCell>> {
    cfg.validate()?;
    let mut cells = Vec::new();
    for &amplitude in &cfg.amplitudes {
        for &frequency_hz in &cfg.frequencies_hz {
            let platoon = cfg.platoon(amplitude, frequency_hz);
            cells.push(measure_platoon(driver, road, motivation, &platoon, cfg.settle_s, seed, |_| {})?);
        }
    }
    Ok(cells)
}

/// Drives one `platoon` (which must have a disturbance) until `settle_s` after its disturbance, calling
/// `each(lane)` after every decision, and reads its string stability.
pub fn measure_platoon(
    driver: &mut dyn Driver,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    platoon: &PlatoonConfig,
    settle_s: f32,
    seed: u64,
    mut each: impl FnMut(&Lane),
) -> Result<StringCell> {
    let d = platoon
        .disturbance
        .ok_or_else(|| Error::config("platoon.disturbance", "string stability needs a disturbance of the head"))?;
    let (amplitude, frequency_hz) = (d.amplitude, d.frequency_hz);
    let end = d.end_s() + settle_s;
    let total = decisions(end, road.decision_interval_s);
    let start = d.start_s as f64;
    // The same platoon without the disturbance, decision by decision: a driver that has not settled
    // (or never settles) by the start would otherwise have its own motion counted as a response.
    let undisturbed = PlatoonConfig { disturbance: None, ..platoon.clone() };
    let mut lane = Lane::platoon(road, layout_of(driver), motivation, &undisturbed, seed)?;
    let mut reference: Vec<Vec<f32>> = Vec::new();
    drive(&mut lane, driver, total, |lane| {
        if lane.time_s() > start {
            reference.push(lane.vehicles().map(|v| v.speed).collect());
        }
    })?;
    let followers =
        |speeds: &[f32]| speeds[1..].iter().copied().fold((f32::MAX, f32::MIN), |(lo, hi), v| (lo.min(v), hi.max(v)));
    let (lo, hi) =
        reference.iter().map(|s| followers(s)).fold((f32::MAX, f32::MIN), |(a, b), (lo, hi)| (a.min(lo), b.max(hi)));
    let mut lane = Lane::platoon(road, layout_of(driver), motivation, platoon, seed)?;
    let n = lane.len();
    let mut deviations: Vec<Vec<f32>> = vec![Vec::new(); n];
    let mut min_gap = f32::INFINITY;
    let mut row = 0;
    drive(&mut lane, driver, total, |lane| {
        each(lane);
        if lane.time_s() > start {
            for v in lane.vehicles() {
                deviations[v.index].push(v.speed - reference[row][v.index]);
                if let Some(g) = v.gap {
                    min_gap = min_gap.min(g);
                }
            }
            row += 1;
        }
    })?;
    let norms: Vec<f32> = deviations.iter().map(|e| l2(e.iter().copied())).collect();
    let ratios: Vec<f32> = (1..n).map(|k| norms[k] / norms[k - 1].max(1e-9)).collect();
    // Once the disturbance has died down to a hundredth of the head's, the ratios of what is left (a
    // hundredth of a hundredth, down to the float resolution) say nothing about the driver.
    let floor = DEAD_SHARE * norms[0];
    let max_ratio = (1..n).filter(|&k| norms[k - 1] >= floor).map(|k| ratios[k - 1]).fold(0.0, f32::max);
    Ok(StringCell {
        amplitude,
        frequency_hz,
        head_peak_acceleration: d.peak_acceleration(),
        head_to_tail: norms[n - 1] / norms[0].max(1e-9),
        stable: max_ratio <= 1.0,
        max_ratio,
        ratios,
        collisions: lane.collisions(),
        min_gap_m: min_gap,
        undisturbed_speed_range: if reference.is_empty() { 0.0 } else { hi - lo },
    })
}
