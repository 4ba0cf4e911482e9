//! Observations from Python: single driver states and float32 buffers of many, checked by the
//! simulator's rule (`DriverState::check`, the Policy service's too) and observed by the one shared
//! function; the layouts' features and signs; the control zones.

use genepi_sim::{DriverState, LEADERS, Layout, Leader, OBS_DIM, OBSERVATION_LAYOUT, ZONES, ZoneGeometry, observe};
use pyo3::buffer::{Element, PyBuffer};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

pub(crate) fn layout_of(n: u32) -> PyResult<Layout> {
    Layout::try_from(n).map_err(|e| PyValueError::new_err(format!("layout: {e}")))
}

/// The observation features of `layout` in order: `(name, scaling)`.
#[pyfunction]
#[pyo3(signature = (layout = OBSERVATION_LAYOUT))]
pub(crate) fn features(layout: u32) -> PyResult<Vec<(&'static str, &'static str)>> {
    Ok(layout_of(layout)?.features().to_vec())
}

/// Layout 3's monotone signs per feature (`None` for layouts 1–2).
#[pyfunction]
#[pyo3(signature = (layout = OBSERVATION_LAYOUT))]
pub(crate) fn monotone_signs(layout: u32) -> PyResult<Option<Vec<i8>>> {
    Ok(layout_of(layout)?.monotone_signs().map(|s| s.to_vec()))
}

/// The control zones' speeds (`None`: empty) of a driver at `speed` from the vehicles ahead as
/// `(distance from its front to their rear m, speed m/s)`, nearest first, leaders included, as the
/// simulator builds them in `layout` (`genepi_sim::zone_speeds`).
#[pyfunction]
#[pyo3(signature = (layout, speed, ahead, speed_limit, zone_headway_s = 1.5, zone_min_width_m = 10.0))]
pub(crate) fn zone_speeds(
    layout: u32,
    speed: f32,
    ahead: Vec<(f32, f32)>,
    speed_limit: f32,
    zone_headway_s: f32,
    zone_min_width_m: f32,
) -> PyResult<Vec<Option<f32>>> {
    let geometry = ZoneGeometry { headway_s: zone_headway_s, min_width_m: zone_min_width_m, speed_limit };
    Ok(genepi_sim::zone_speeds(layout_of(layout)?, geometry, speed, ahead).to_vec())
}

/// One driver state, each value checked by the simulator's rule (the `Policy` service's too, so that
/// whatever observe() takes here, the service takes); `at` names the driver in a batch: `speed[3]`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn driver_state(
    at: &str,
    v: f32,
    desired_speed: f32,
    risk_threshold: f32,
    zone_speeds: [Option<f32>; ZONES],
    leaders: [Option<(f32, f32)>; LEADERS],
    speed_limit: f32,
) -> PyResult<DriverState> {
    let d = DriverState {
        speed: v,
        desired_speed,
        risk_threshold,
        zone_speeds,
        leaders: leaders.map(|l| l.map(|(gap, speed)| Leader { gap, speed })),
        speed_limit,
    };
    d.check().map_err(|e| PyValueError::new_err(format!("{}{at}: {}", e.field, e.problem)))?;
    Ok(d)
}

/// The 11-float observation of one driver (the simulator's and the policy service's `observe()`):
/// speeds in m/s, `zone_speeds` nearest first (at most 4, `None` or omitted: empty), `leaders` as
/// `(gap_m, speed)` nearest first (at most 2 used, as the service does).
#[pyfunction]
#[pyo3(name = "observe", signature = (speed, desired_speed, risk_threshold, zone_speeds, leaders, speed_limit, layout = OBSERVATION_LAYOUT))]
pub(crate) fn observe_one(
    speed: f32,
    desired_speed: f32,
    risk_threshold: f32,
    zone_speeds: Vec<Option<f32>>,
    leaders: Vec<(f32, f32)>,
    speed_limit: f32,
    layout: u32,
) -> PyResult<Vec<f32>> {
    let layout = layout_of(layout)?;
    if zone_speeds.len() > ZONES {
        return Err(PyValueError::new_err(format!(
            "zone_speeds: has {} zones; the policy observes {ZONES}",
            zone_speeds.len()
        )));
    }
    let mut zones = [None; ZONES];
    zones[..zone_speeds.len()].copy_from_slice(&zone_speeds);
    let mut ls = [None; LEADERS];
    for (k, l) in leaders.into_iter().take(LEADERS).enumerate() {
        ls[k] = Some(l);
    }
    let d = driver_state("", speed, desired_speed, risk_threshold, zones, ls, speed_limit)?;
    Ok(observe(&d, layout).to_vec())
}

pub(crate) fn read<T: Element + Copy>(py: Python<'_>, name: &str, b: &PyBuffer<T>, n: usize) -> PyResult<Vec<T>> {
    if b.item_count() != n {
        return Err(PyValueError::new_err(format!("{name}: {} values, expected {n}", b.item_count())));
    }
    b.to_vec(py)
}

pub(crate) fn write<T: Element + Copy>(py: Python<'_>, name: &str, b: &PyBuffer<T>, values: &[T]) -> PyResult<()> {
    if b.item_count() != values.len() {
        return Err(PyValueError::new_err(format!(
            "{name}: room for {} values, expected {}",
            b.item_count(),
            values.len()
        )));
    }
    if b.readonly() {
        return Err(PyValueError::new_err(format!("{name}: the buffer is read-only")));
    }
    b.copy_from_slice(py, values)
}

/// Observations of `n` drivers from float32 buffers: `speed`, `desired_speed`, `risk_threshold`,
/// `speed_limit` (`n` each), `zone_speeds` (`n × 4`, NaN for an empty zone), `leader_gaps` and
/// `leader_speeds` (`n × 2`, NaN gap for no leader); writes `n × 11` floats of `layout` into `out`.
#[pyfunction]
#[pyo3(signature = (speed, desired_speed, risk_threshold, zone_speeds, leader_gaps, leader_speeds, speed_limit, out, layout = OBSERVATION_LAYOUT))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn observe_batch(
    py: Python<'_>,
    speed: PyBuffer<f32>,
    desired_speed: PyBuffer<f32>,
    risk_threshold: PyBuffer<f32>,
    zone_speeds: PyBuffer<f32>,
    leader_gaps: PyBuffer<f32>,
    leader_speeds: PyBuffer<f32>,
    speed_limit: PyBuffer<f32>,
    out: PyBuffer<f32>,
    layout: u32,
) -> PyResult<()> {
    let layout = layout_of(layout)?;
    let n = speed.item_count();
    let v = read(py, "speed", &speed, n)?;
    let ds = read(py, "desired_speed", &desired_speed, n)?;
    let rt = read(py, "risk_threshold", &risk_threshold, n)?;
    let zs = read(py, "zone_speeds", &zone_speeds, n * ZONES)?;
    let lg = read(py, "leader_gaps", &leader_gaps, n * LEADERS)?;
    let lv = read(py, "leader_speeds", &leader_speeds, n * LEADERS)?;
    let sl = read(py, "speed_limit", &speed_limit, n)?;
    let mut obs = Vec::with_capacity(n * OBS_DIM);
    for i in 0..n {
        let mut zones = [None; ZONES];
        for (k, z) in zones.iter_mut().enumerate() {
            let x = zs[i * ZONES + k];
            *z = (!x.is_nan()).then_some(x);
        }
        let mut leaders = [None; LEADERS];
        for (k, l) in leaders.iter_mut().enumerate() {
            let g = lg[i * LEADERS + k];
            *l = (!g.is_nan()).then_some((g, lv[i * LEADERS + k]));
        }
        // A second leader counts only behind a first one (observe() ignores it otherwise).
        if leaders[0].is_none() {
            leaders[1] = None;
        }
        let d = driver_state(&format!("[{i}]"), v[i], ds[i], rt[i], zones, leaders, sl[i])?;
        obs.extend_from_slice(&observe(&d, layout));
    }
    write(py, "out", &out, &obs)
}
