//! Driving a [`Lane`]: one batched call of the driver per decision for every driver on it.

use crate::error::Result;
use genepi_actor::{Driver, Error as ActorError};
use genepi_sim::{Lane, Layout};

/// The observation layout whose control zones `driver` reads (a policy's own; IDM reads none).
pub fn layout_of(driver: &dyn Driver) -> Layout {
    driver.layout().unwrap_or(Layout::DEFAULT)
}

/// Drives `lane` for `decisions` decisions with `driver` (driver `k` of the lane is agent id `k`), calling
/// `each(lane)` after every decision. An answer that is not a finite number is refused before the lane
/// moves.
pub fn drive(lane: &mut Lane, driver: &mut dyn Driver, decisions: u64, mut each: impl FnMut(&Lane)) -> Result<()> {
    let ids: Vec<u32> = (0..lane.states().len() as u32).collect();
    let mut actions = vec![0.0f32; ids.len()];
    for _ in 0..decisions {
        driver.act(lane.states(), &ids, &mut actions)?;
        if let Some(k) = actions.iter().position(|a| !a.is_finite()) {
            return Err(ActorError::Driver {
                driver: driver.name(),
                problem: format!("answered {} for driver {k}", actions[k]),
            }
            .into());
        }
        lane.step(&actions)?;
        each(lane);
    }
    Ok(())
}

/// Decisions in `seconds` on a road that decides every `decision_interval_s`.
pub fn decisions(seconds: f32, decision_interval_s: f32) -> u64 {
    (seconds / decision_interval_s).round().max(0.0) as u64
}

/// The slowest and the fastest speed on `lane` and the mean of all, m/s.
pub fn speed_range(lane: &Lane) -> (f32, f32, f64) {
    let (mut lo, mut hi, mut sum) = (f32::INFINITY, f32::NEG_INFINITY, 0.0f64);
    for v in lane.vehicles() {
        (lo, hi) = (lo.min(v.speed), hi.max(v.speed));
        sum += v.speed as f64;
    }
    (lo, hi, sum / lane.len().max(1) as f64)
}
