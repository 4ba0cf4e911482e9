//! One lane experiment (a closed ring, or a platoon behind a disturbed head) driven by several drivers
//! on the same seed, every vehicle recorded at every decision (`genepi eval --scenario ring|platoon`),
//! and the recording's `trajectories.csv`.

use crate::error::Result;
use crate::platoon::{StringCell, measure_platoon};
use crate::wave::{WaveConfig, WaveReport, ring_wave_with};
use genepi_actor::Driver;
use genepi_sim::{Lane, LaneVehicle, MotivationConfig, PlatoonConfig, RoadConfig};
use serde::Serialize;

/// Which lane, and how long it is driven.
#[derive(Debug, Clone, PartialEq)]
pub enum LaneExperiment {
    /// A ring: whether a wave forms ([`ring_wave_with`]).
    Ring(WaveConfig),
    /// A platoon whose head drives a disturbance, read until `settle_s` after it ([`measure_platoon`]).
    Platoon {
        /// The platoon, with its disturbance.
        platoon: PlatoonConfig,
        /// Seconds driven after the disturbance.
        settle_s: f32,
    },
}

/// What one driver's run reads (serialised as `{"ring": …}` or `{"platoon": …}`).
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum LaneReading {
    /// The ring's reading.
    Ring(WaveReport),
    /// The platoon's string stability.
    Platoon(StringCell),
}

/// One driver on the experiment's lane.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LaneRun {
    /// Its name.
    pub driver: String,
    /// What the run reads.
    #[serde(flatten)]
    pub reading: LaneReading,
    /// Every vehicle at every decision.
    #[serde(skip)]
    pub samples: Vec<LaneSample>,
}

/// One vehicle of a lane at one decision (a row of a lane's `trajectories.csv`).
#[derive(Debug, Clone, PartialEq)]
pub struct LaneSample {
    /// Lane time, s.
    pub t: f32,
    /// The vehicle.
    pub v: LaneVehicle,
}

/// Drives `experiment` with each of `drivers` in turn, on the same `seed`.
pub fn record(
    drivers: Vec<(&str, &mut dyn Driver)>,
    road: &RoadConfig,
    motivation: &MotivationConfig,
    experiment: &LaneExperiment,
    seed: u64,
) -> Result<Vec<LaneRun>> {
    let mut runs = Vec::with_capacity(drivers.len());
    for (name, driver) in drivers {
        let mut samples = Vec::new();
        let record = |lane: &Lane| {
            let t = lane.time_s() as f32;
            samples.extend(lane.vehicles().map(|v| LaneSample { t, v }));
        };
        let reading = match experiment {
            LaneExperiment::Ring(wave) => {
                LaneReading::Ring(ring_wave_with(driver, road, motivation, wave, seed, record)?)
            }
            LaneExperiment::Platoon { platoon, settle_s } => {
                LaneReading::Platoon(measure_platoon(driver, road, motivation, platoon, *settle_s, seed, record)?)
            }
        };
        runs.push(LaneRun { driver: name.to_owned(), reading, samples });
    }
    Ok(runs)
}

/// Columns of a lane recording (`genepi eval --scenario ring|platoon`'s `trajectories.csv`).
pub const LANE_COLUMNS: &str = "driver,t,vehicle,position,odometer,v,a,gap,desired_speed,delta,scripted";

/// Writes the recordings of `runs` as CSV with [`LANE_COLUMNS`].
pub fn lane_csv(runs: &[LaneRun], w: &mut dyn std::io::Write) -> std::io::Result<()> {
    writeln!(w, "{LANE_COLUMNS}")?;
    for run in runs {
        for r in &run.samples {
            let v = &r.v;
            let gap = v.gap.map_or(String::new(), |g| format!("{g:.3}"));
            writeln!(
                w,
                "{},{:.1},{},{:.3},{:.3},{:.3},{:.3},{gap},{:.3},{:.3},{}",
                run.driver,
                r.t,
                v.index,
                v.position,
                v.odometer,
                v.speed,
                v.acceleration,
                v.desired_speed,
                v.risk_threshold,
                v.scripted as u8
            )?;
        }
    }
    Ok(())
}
