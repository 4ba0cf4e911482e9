//! The fundamental diagram: rings of rising density, each driven past a warm-up and then measured.
//! On a ring the flow past any point, averaged over time, is the density times the space-mean speed:
//! `q = (1/L) Σ v_i`.

use crate::drive::{decisions, drive, layout_of, speed_range};
use crate::error::{Error, Result};
use genepi_actor::Driver;
use genepi_sim::{Lane, MotivationConfig, RingConfig, RoadConfig};
use serde::{Deserialize, Serialize};

/// How the diagram is measured.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DiagramConfig {
    /// The ring's circumference, m (the training road's 2 km).
    pub length_m: f32,
    /// Densities, vehicles per km (each rounded to whole vehicles).
    pub densities_per_km: Vec<f32>,
    /// Seconds discarded before measuring.
    pub warmup_s: f32,
    /// Seconds measured.
    pub measure_s: f32,
    /// Start-position jitter, m (see [`RingConfig::jitter_m`]).
    pub jitter_m: f32,
    /// Acceleration noise, m/s² (see [`RingConfig::noise_m_s2`]).
    pub noise_m_s2: f32,
}

impl Default for DiagramConfig {
    fn default() -> Self {
        Self {
            length_m: 2000.0,
            densities_per_km: vec![
                5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 60.0, 70.0, 80.0, 100.0, 120.0,
            ],
            warmup_s: 300.0,
            measure_s: 300.0,
            jitter_m: 0.5,
            noise_m_s2: 0.0,
        }
    }
}

/// One density's reading.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DiagramPoint {
    /// Vehicles per km (of the whole vehicles placed).
    pub density_per_km: f32,
    /// Vehicles on the ring.
    pub vehicles: usize,
    /// Vehicles per hour.
    pub flow_per_h: f32,
    /// Space-mean speed, m/s.
    pub mean_speed: f32,
    /// Mean over the measurement of the spread (max − min) of speeds around the ring, m/s: 0 in a
    /// steady state, large in stop-and-go traffic.
    pub speed_spread: f32,
    /// Collisions over the whole run.
    pub collisions: u64,
}

/// A measured fundamental diagram.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Diagram {
    /// Every density, in the order measured.
    pub points: Vec<DiagramPoint>,
    /// The highest flow measured, vehicles per hour.
    pub capacity_per_h: f32,
    /// The density at which it was measured, vehicles per km.
    pub critical_density_per_km: f32,
}

/// The ring of `density` per km on `cfg`'s circumference.
pub fn ring_at(cfg: &DiagramConfig, density_per_km: f32) -> RingConfig {
    RingConfig {
        length_m: cfg.length_m,
        vehicles: (density_per_km * cfg.length_m / 1000.0).round() as usize,
        jitter_m: cfg.jitter_m,
        noise_m_s2: cfg.noise_m_s2,
        ..RingConfig::default()
    }
}

/// The flow, mean speed and speed spread of `ring` driven by `driver` (motivations from `motivation`).
pub fn measure_ring(
    driver: &mut dyn Driver,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    ring: &RingConfig,
    warmup_s: f32,
    measure_s: f32,
    seed: u64,
) -> Result<DiagramPoint> {
    let mut lane = Lane::ring(road, layout_of(driver), motivation, ring, seed)?;
    drive(&mut lane, driver, decisions(warmup_s, road.decision_interval_s), |_| {})?;
    let (mut speed_sum, mut spread_sum, mut samples) = (0.0f64, 0.0f64, 0u64);
    drive(&mut lane, driver, decisions(measure_s, road.decision_interval_s), |lane| {
        let (lo, hi, mean) = speed_range(lane);
        speed_sum += mean;
        spread_sum += (hi - lo) as f64;
        samples += 1;
    })?;
    let k = samples.max(1) as f64;
    let mean_speed = (speed_sum / k) as f32;
    let density_per_km = ring.density_per_km();
    Ok(DiagramPoint {
        density_per_km,
        vehicles: ring.vehicles,
        flow_per_h: mean_speed * density_per_km * 3.6,
        mean_speed,
        speed_spread: (spread_sum / k) as f32,
        collisions: lane.collisions(),
    })
}

/// The fundamental diagram of `driver` over `cfg`'s densities.
pub fn fundamental_diagram(
    driver: &mut dyn Driver,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    cfg: &DiagramConfig,
    seed: u64,
) -> Result<Diagram> {
    if cfg.densities_per_km.is_empty() || cfg.densities_per_km.iter().any(|d| !(d.is_finite() && *d > 0.0)) {
        return Err(Error::config("diagram.densities_per_km", "needs at least one, each a positive number"));
    }
    let mut points = Vec::with_capacity(cfg.densities_per_km.len());
    for &density in &cfg.densities_per_km {
        let ring = ring_at(cfg, density);
        points.push(measure_ring(driver, road, motivation, &ring, cfg.warmup_s, cfg.measure_s, seed)?);
    }
    let best = points.iter().max_by(|a, b| a.flow_per_h.total_cmp(&b.flow_per_h)).expect("at least one density");
    Ok(Diagram { capacity_per_h: best.flow_per_h, critical_density_per_km: best.density_per_km, points })
}
