//! The ring-road experiment (Sugiyama et al., New J. Phys. 2008: 22 vehicles on a 230 m ring form a
//! stop-and-go wave on their own): whether a wave forms, its amplitude, and its speed.
//!
//! The wave speed is read from the speed field around the ring: at times `t` and `t + τ` (τ = 5 s, one
//! pair every 5 s of the measurement) the speed profile (vehicles' speeds at their positions,
//! interpolated around the ring, mean removed) is cross-correlated over shifts, and the median best
//! shift over τ is the speed at which the pattern moves (negative: upstream, against the traffic).
//! Robust to several waves of one speed, unlike following the slowest vehicle; unambiguous for waves
//! slower than half their wavelength (and half the ring) per τ. A pattern that changes shape as it
//! moves (not a rigid travelling wave) gives a speed that depends somewhat on τ.

use crate::drive::{decisions, drive, layout_of, speed_range};
use crate::error::Result;
use genepi_actor::Driver;
use genepi_sim::{Lane, MotivationConfig, RingConfig, RoadConfig};
use serde::{Deserialize, Serialize};

/// How the ring experiment runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WaveConfig {
    /// The ring (Sugiyama et al.: 22 vehicles on 230 m).
    pub ring: RingConfig,
    /// Seconds driven in all.
    pub duration_s: f32,
    /// The last seconds, over which the wave is read.
    pub measure_s: f32,
}

impl Default for WaveConfig {
    fn default() -> Self {
        Self::sugiyama()
    }
}

impl WaveConfig {
    /// Sugiyama et al.'s ring: 22 vehicles on 230 m, 10 minutes.
    pub fn sugiyama() -> Self {
        WaveConfig {
            ring: RingConfig { length_m: 230.0, vehicles: 22, jitter_m: 0.5, ..RingConfig::default() },
            duration_s: 600.0,
            measure_s: 300.0,
        }
    }

    /// Sugiyama et al.'s density on the training road's 2 km (191 vehicles).
    pub fn paper_road() -> Self {
        let mut c = Self::sugiyama();
        c.ring.length_m = 2000.0;
        c.ring.vehicles = (22.0f32 * 2000.0 / 230.0).round() as usize;
        c
    }
}

/// A wave forms when the speeds around the ring spread by at least this much, on average over the
/// measurement, m/s (a steady ring spreads by 0).
pub const WAVE_SPREAD_M_S: f32 = 1.0;
/// A ring whose fastest vehicle stays below this speed throughout the measurement is in gridlock, m/s.
pub const GRIDLOCK_SPEED_M_S: f32 = 0.1;
/// Seconds between the two speed profiles whose shift gives the wave speed.
pub const WAVE_LAG_S: f32 = 5.0;
/// Seconds between two such pairs.
pub const WAVE_PAIR_EVERY_S: f32 = 5.0;
/// The fastest wave looked for, m/s, either way (human waves: 4–6 m/s upstream; a driver that reacts
/// to the zones far ahead can pass an oscillation upstream much faster).
pub const WAVE_MAX_SPEED_M_S: f32 = 100.0;

/// One vehicle at one recorded time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RingSample {
    /// Seconds.
    pub t: f32,
    /// Vehicle index.
    pub vehicle: usize,
    /// Position on the ring, m.
    pub position: f32,
    /// Speed, m/s.
    pub speed: f32,
}

/// The ring experiment's reading.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WaveReport {
    /// Vehicles.
    pub vehicles: usize,
    /// Circumference, m.
    pub length_m: f32,
    /// Space-mean speed over the measurement, m/s.
    pub mean_speed: f32,
    /// Flow, vehicles per hour.
    pub flow_per_h: f32,
    /// Mean spread (max − min) of the speeds around the ring over the measurement, m/s.
    pub speed_spread: f32,
    /// The lowest speed of any vehicle over the measurement, m/s.
    pub min_speed: f32,
    /// The spread reached [`WAVE_SPREAD_M_S`].
    pub wave_forms: bool,
    /// A wave formed and some vehicle stood in it (below 1 m/s): stop-and-go.
    pub stop_and_go: bool,
    /// No vehicle moved faster than 0.1 m/s during the whole measurement: the ring is jammed for good.
    pub gridlock: bool,
    /// The wave's speed, km/h (negative: upstream); `None` without a wave.
    pub wave_speed_km_h: Option<f32>,
    /// Collisions over the whole run.
    pub collisions: u64,
    /// Every vehicle every second (for the time–space figure).
    #[serde(skip)]
    pub samples: Vec<RingSample>,
}

impl WaveReport {
    /// What the ring did, in a word: `gridlock`, `stop-and-go`, `yes` (a wave formed) or `no`.
    pub fn verdict(&self) -> &'static str {
        if self.gridlock {
            "gridlock"
        } else if self.stop_and_go {
            "stop-and-go"
        } else if self.wave_forms {
            "yes"
        } else {
            "no"
        }
    }
}

/// The ring experiment with `driver`.
pub fn ring_wave(
    driver: &mut dyn Driver,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    cfg: &WaveConfig,
    seed: u64,
) -> Result<WaveReport> {
    ring_wave_with(driver, road, motivation, cfg, seed, |_| {})
}

/// [`ring_wave`], calling `each(lane)` after every decision.
pub fn ring_wave_with(
    driver: &mut dyn Driver,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    cfg: &WaveConfig,
    seed: u64,
    mut each: impl FnMut(&Lane),
) -> Result<WaveReport> {
    let mut lane = Lane::ring(road, layout_of(driver), motivation, &cfg.ring, seed)?;
    let length = cfg.ring.length_m as f64;
    let measure_from = (cfg.duration_s - cfg.measure_s.min(cfg.duration_s)) as f64;
    let every = (1.0 / road.decision_interval_s).round().max(1.0) as u64;
    let lag = (WAVE_LAG_S / road.decision_interval_s).round().max(1.0) as usize;
    let pair_every = (WAVE_PAIR_EVERY_S / road.decision_interval_s).round().max(1.0) as usize;
    let mut samples = Vec::new();
    let mut profiles: Vec<Vec<f32>> = Vec::new();
    let (mut speed_sum, mut spread_sum, mut count) = (0.0f64, 0.0f64, 0u64);
    let (mut min_speed, mut max_speed) = (f32::INFINITY, 0.0f32);
    let mut decision = 0u64;
    drive(&mut lane, driver, decisions(cfg.duration_s, road.decision_interval_s), |lane| {
        each(lane);
        decision += 1;
        let t = lane.time_s();
        if decision.is_multiple_of(every) {
            samples.extend(lane.vehicles().map(|v| RingSample {
                t: t as f32,
                vehicle: v.index,
                position: v.position as f32,
                speed: v.speed,
            }));
        }
        if t <= measure_from {
            return;
        }
        let (lo, hi, mean) = speed_range(lane);
        speed_sum += mean;
        spread_sum += (hi - lo) as f64;
        min_speed = min_speed.min(lo);
        max_speed = max_speed.max(hi);
        count += 1;
        profiles.push(speed_profile(lane, length));
    })?;
    let k = count.max(1) as f64;
    let mean_speed = (speed_sum / k) as f32;
    let speed_spread = (spread_sum / k) as f32;
    let wave_forms = speed_spread >= WAVE_SPREAD_M_S;
    let shift_max = (WAVE_MAX_SPEED_M_S * WAVE_LAG_S) as usize;
    let wave_speed_km_h = wave_forms
        .then(|| wave_speed(&profiles, lag, pair_every, shift_max, lag as f32 * road.decision_interval_s))
        .flatten()
        .map(|mps| mps * 3.6);
    Ok(WaveReport {
        vehicles: cfg.ring.vehicles,
        length_m: cfg.ring.length_m,
        mean_speed,
        flow_per_h: mean_speed * cfg.ring.density_per_km() * 3.6,
        speed_spread,
        min_speed,
        wave_forms,
        stop_and_go: wave_forms && min_speed < 1.0,
        gridlock: max_speed < GRIDLOCK_SPEED_M_S,
        wave_speed_km_h,
        collisions: lane.collisions(),
        samples,
    })
}

/// The speed around the ring on a 1 m grid, interpolated linearly between vehicles, mean removed.
fn speed_profile(lane: &Lane, length: f64) -> Vec<f32> {
    let mut at: Vec<(f64, f32)> = lane.vehicles().map(|v| (v.position, v.speed)).collect();
    at.sort_by(|a, b| a.0.total_cmp(&b.0));
    let cells = length.ceil() as usize;
    let mut profile = vec![0.0f32; cells];
    let n = at.len();
    let mut j = 0; // at[j] is the first vehicle at or beyond x
    for (c, p) in profile.iter_mut().enumerate() {
        let x = c as f64 + 0.5;
        while j < n && at[j].0 < x {
            j += 1;
        }
        let (behind, ahead) = if j == 0 || j == n {
            // Between the last vehicle and the first, across the ring's seam.
            let (b, a) = (at[n - 1], at[0]);
            let b = (b.0 - if j == 0 { length } else { 0.0 }, b.1);
            let a = (a.0 + if j == n { length } else { 0.0 }, a.1);
            (b, a)
        } else {
            (at[j - 1], at[j])
        };
        let w = if ahead.0 > behind.0 { ((x - behind.0) / (ahead.0 - behind.0)).clamp(0.0, 1.0) } else { 0.5 };
        *p = behind.1 + (w as f32) * (ahead.1 - behind.1);
    }
    let mean = profile.iter().sum::<f32>() / cells as f32;
    profile.iter_mut().for_each(|p| *p -= mean);
    profile
}

/// The median, over pairs of profiles `lag` decisions apart (one pair every `every` decisions), of the
/// shift (within ±`shift_max` cells) that best aligns the later one with the earlier, over `lag_s`: m/s.
/// `None` without a pair.
fn wave_speed(profiles: &[Vec<f32>], lag: usize, every: usize, shift_max: usize, lag_s: f32) -> Option<f32> {
    let mut speeds: Vec<f32> = profiles
        .iter()
        .zip(profiles.iter().skip(lag))
        .step_by(every)
        .filter_map(|(a, b)| best_shift(a, b, shift_max).map(|s| s / lag_s))
        .collect();
    if speeds.is_empty() {
        return None;
    }
    speeds.sort_by(f32::total_cmp);
    Some(speeds[speeds.len() / 2])
}

/// The shift `s` (cells, refined between cells by a parabola) maximising `Σ_x a(x) · b(x + s)` around the
/// ring; `None` for flat profiles.
fn best_shift(a: &[f32], b: &[f32], shift_max: usize) -> Option<f32> {
    let n = a.len() as isize;
    let reach = (shift_max as isize).min(n / 2 - 1).max(1);
    let corr = |s: isize| -> f64 {
        a.iter().enumerate().map(|(x, &ax)| ax as f64 * b[(x as isize + s).rem_euclid(n) as usize] as f64).sum()
    };
    let scores: Vec<(isize, f64)> = (-reach..=reach).map(|s| (s, corr(s))).collect();
    let &(s, best) = scores.iter().max_by(|x, y| x.1.total_cmp(&y.1))?;
    if best <= 0.0 {
        return None;
    }
    let (l, r) = (corr(s - 1), corr(s + 1));
    let curvature = l - 2.0 * best + r;
    let offset = if curvature < 0.0 { 0.5 * (l - r) / curvature } else { 0.0 };
    Some((s as f64 + offset.clamp(-0.5, 0.5)) as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_best_shift_finds_a_moved_pattern_across_the_seam() {
        let n = 230;
        let bump = |centre: f32| -> Vec<f32> {
            (0..n)
                .map(|x| {
                    let d = ((x as f32 - centre).rem_euclid(n as f32) + n as f32 / 2.0).rem_euclid(n as f32)
                        - n as f32 / 2.0;
                    (-d * d / 200.0).exp()
                })
                .collect()
        };
        let (a, b) = (bump(5.0), bump(-20.0)); // 25 cells upstream, across 0
        let s = best_shift(&a, &b, 60).unwrap();
        assert!((s + 25.0).abs() < 0.3, "{s}");
        assert!(best_shift(&vec![0.0; n], &vec![0.0; n], 60).is_none());
    }
}
