//! `genepi._sim`: the genepi road for Python, the extension module of the `genepi` distribution.
//!
//! Thin bindings over `genepi-sim`: configs arrive as JSON text (the Python side turns a dict or a TOML
//! file into it), are checked field by field against the same serde types as the Rust side (unknown
//! names refused, `validate()` called) and build the same [`Segment`]s from the same seeds. A [`Road`]
//! holds many segments of one config and steps them all from one buffer of actions per call, writing
//! observations, rewards, ends and masks into buffers the caller owns (numpy arrays), so that a step
//! allocates nothing. Errors are Python exceptions naming the field, never panics.

use genepi_sim::{
    Dist, DriverState, End, EpisodeConfig, Idm, LEADERS, Layout, Leader, MotivationConfig, OBS_DIM, OBSERVATION_LAYOUT,
    ObservationConfig, RewardConfig, RoadConfig, Scenario, Segment, SegmentConfig, TrafficConfig, ZONES, ZoneGeometry,
    observe,
};
use pyo3::buffer::{Element, PyBuffer};
use pyo3::exceptions::{PyIndexError, PyValueError};
use pyo3::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The sections a Python road reads: the segment's (`[road]`, `[episode]`, `[traffic]`, `[motivation]`,
/// `[reward]`, `[observation]`, as in a run's `config.toml`) and the IDM drivers' (`[idm]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct EnvConfig {
    road: RoadConfig,
    episode: EpisodeConfig,
    traffic: TrafficConfig,
    motivation: MotivationConfig,
    reward: RewardConfig,
    observation: ObservationConfig,
    idm: Idm,
}

impl EnvConfig {
    fn segment(&self) -> SegmentConfig {
        SegmentConfig {
            road: self.road.clone(),
            episode: self.episode.clone(),
            traffic: self.traffic.clone(),
            motivation: self.motivation.clone(),
            reward: self.reward.clone(),
            observation: self.observation,
        }
    }

    fn set_segment(&mut self, s: SegmentConfig) {
        self.road = s.road;
        self.episode = s.episode;
        self.traffic = s.traffic;
        self.motivation = s.motivation;
        self.reward = s.reward;
        self.observation = s.observation;
    }
}

/// `genepi.ConfigError(message, field)`, a `ValueError` naming the field.
fn config_error(py: Python<'_>, field: &str, problem: &str) -> PyErr {
    let message = format!("invalid config: {field}: {problem}");
    let made = py
        .import("genepi._errors")
        .and_then(|m| m.getattr("ConfigError"))
        .and_then(|cls| cls.call1((message.clone(), field.to_owned())));
    match made {
        Ok(err) => PyErr::from_value(err),
        Err(_) => PyValueError::new_err(message),
    }
}

fn sim_error(py: Python<'_>, e: genepi_sim::Error) -> PyErr {
    match e {
        genepi_sim::Error::Config { field, problem } => config_error(py, &field, &problem),
        other => PyValueError::new_err(other.to_string()),
    }
}

fn join(path: &str, key: &str) -> String {
    if path.is_empty() { key.to_owned() } else { format!("{path}.{key}") }
}

fn what(v: &Value) -> &'static str {
    match v {
        Value::Null => "nothing (null)",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "a list",
        Value::Object(_) => "a table",
    }
}

/// Checks `given` against the shape of the default config `default`, so that an unknown name or a value
/// of the wrong kind is refused with its dotted path (serde's own messages do not carry it). A default
/// object with a `kind` key is a distribution: `given` must deserialise as one.
fn check_tree(path: &str, given: &Value, default: &Value) -> Result<(), (String, String)> {
    match default {
        Value::Object(d) if d.contains_key("kind") => {
            serde_json::from_value::<Dist>(given.clone()).map(|_| ()).map_err(|e| (path.to_owned(), e.to_string()))
        }
        Value::Object(d) => {
            let Value::Object(g) = given else {
                return Err((path.to_owned(), format!("must be a table, got {}", what(given))));
            };
            for (k, v) in g {
                let p = join(path, k);
                match d.get(k) {
                    Some(dv) => check_tree(&p, v, dv)?,
                    None => {
                        let known: Vec<&str> = d.keys().map(String::as_str).collect();
                        return Err((p, format!("unknown field (expected one of {})", known.join(", "))));
                    }
                }
            }
            Ok(())
        }
        Value::Number(dn) => match given {
            Value::Number(n) if dn.is_u64() && !n.is_u64() => {
                Err((path.to_owned(), format!("{n} must be a whole number ≥ 0")))
            }
            Value::Number(_) => Ok(()),
            other => Err((path.to_owned(), format!("must be a number, got {}", what(other)))),
        },
        Value::Bool(_) if !given.is_boolean() => {
            Err((path.to_owned(), format!("must be a boolean, got {}", what(given))))
        }
        Value::String(_) if !given.is_string() => {
            Err((path.to_owned(), format!("must be a string, got {}", what(given))))
        }
        _ => Ok(()),
    }
}

fn positive(py: Python<'_>, field: &str, v: f32) -> PyResult<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(config_error(py, field, &format!("{v} must be a positive number")))
    }
}

/// Parses, completes and checks a config: JSON text of a table with any of the sections of
/// [`EnvConfig`]; `vehicles` overrides `traffic.vehicles`; `scenario` (a shipped scenario's name) turns
/// the road into that scenario's.
fn resolve(py: Python<'_>, json: &str, vehicles: Option<usize>, scenario: Option<&str>) -> PyResult<EnvConfig> {
    let given: Value =
        serde_json::from_str(json).map_err(|e| PyValueError::new_err(format!("config is not JSON: {e}")))?;
    let default = serde_json::to_value(EnvConfig::default()).map_err(|e| PyValueError::new_err(e.to_string()))?;
    check_tree("", &given, &default).map_err(|(field, problem)| {
        let field = if field.is_empty() { "config".to_owned() } else { field };
        config_error(py, &field, &problem)
    })?;
    let mut cfg: EnvConfig = serde_json::from_value(given).map_err(|e| config_error(py, "config", &e.to_string()))?;
    let mut seg = cfg.segment();
    if let Some(v) = vehicles {
        seg.traffic.vehicles = v;
    }
    if let Some(name) = scenario {
        let s: Scenario = name.parse().map_err(|e: genepi_sim::Error| config_error(py, "scenario", &e.to_string()))?;
        let n = seg.traffic.vehicles;
        seg = s.config(&seg, n);
    }
    seg.validate().map_err(|e| sim_error(py, e))?;
    cfg.set_segment(seg);
    let i = &cfg.idm;
    positive(py, "idm.max_acceleration", i.max_acceleration)?;
    positive(py, "idm.comfortable_deceleration", i.comfortable_deceleration)?;
    positive(py, "idm.exponent", i.exponent)?;
    if !(i.time_headway_s.is_finite() && i.time_headway_s >= 0.0) {
        return Err(config_error(py, "idm.time_headway_s", &format!("{} must be ≥ 0", i.time_headway_s)));
    }
    if !(i.min_gap_m.is_finite() && i.min_gap_m >= 0.0) {
        return Err(config_error(py, "idm.min_gap_m", &format!("{} must be ≥ 0", i.min_gap_m)));
    }
    Ok(cfg)
}

fn to_json(cfg: &EnvConfig) -> PyResult<String> {
    serde_json::to_string(cfg).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The full config (every default filled in) of `config_json` as JSON text, after the same checks as
/// [`Road`]: `vehicles` overrides `traffic.vehicles`, `scenario` names a shipped scenario.
#[pyfunction]
#[pyo3(signature = (config_json, vehicles=None, scenario=None))]
fn resolve_config(
    py: Python<'_>,
    config_json: &str,
    vehicles: Option<usize>,
    scenario: Option<&str>,
) -> PyResult<String> {
    to_json(&resolve(py, config_json, vehicles, scenario)?)
}

/// The default config as JSON text.
#[pyfunction]
fn default_config() -> PyResult<String> {
    to_json(&EnvConfig::default())
}

/// Names of the shipped scenarios.
#[pyfunction]
fn scenarios() -> Vec<&'static str> {
    Scenario::ALL.iter().map(|s| s.name()).collect()
}

fn layout_of(n: u32) -> PyResult<Layout> {
    Layout::try_from(n).map_err(|e| PyValueError::new_err(format!("layout: {e}")))
}

/// The observation features of `layout` in order: `(name, scaling)`.
#[pyfunction]
#[pyo3(signature = (layout = OBSERVATION_LAYOUT))]
fn features(layout: u32) -> PyResult<Vec<(&'static str, &'static str)>> {
    Ok(layout_of(layout)?.features().to_vec())
}

/// Layout 3's monotone signs per feature (`None` for layouts 1–2).
#[pyfunction]
#[pyo3(signature = (layout = OBSERVATION_LAYOUT))]
fn monotone_signs(layout: u32) -> PyResult<Option<Vec<i8>>> {
    Ok(layout_of(layout)?.monotone_signs().map(|s| s.to_vec()))
}

/// The control zones' speeds (`None`: empty) of a driver at `speed` from the vehicles ahead as
/// `(distance from its front to their rear m, speed m/s)`, nearest first, leaders included, as the
/// simulator builds them in `layout` (`genepi_sim::zone_speeds`).
#[pyfunction]
#[pyo3(signature = (layout, speed, ahead, speed_limit, zone_headway_s = 1.5, zone_min_width_m = 10.0))]
fn zone_speeds(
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
fn driver_state(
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
fn observe_one(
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

fn read<T: Element + Copy>(py: Python<'_>, name: &str, b: &PyBuffer<T>, n: usize) -> PyResult<Vec<T>> {
    if b.item_count() != n {
        return Err(PyValueError::new_err(format!("{name}: {} values, expected {n}", b.item_count())));
    }
    b.to_vec(py)
}

fn write<T: Element + Copy>(py: Python<'_>, name: &str, b: &PyBuffer<T>, values: &[T]) -> PyResult<()> {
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
fn observe_batch(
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

/// Most agent slots one [`Road`] holds (all its segments together): far beyond any run's, and small
/// enough that building one cannot exhaust memory by a typo.
const MAX_SLOTS: usize = 10_000_000;

/// Many segments of one config, stepped together: the vectorised road behind `genepi.env`.
///
/// Buffers are flat, C order: `segments × agents` for per-slot values, `× 11` for observations; masks
/// are `uint8` (0 or 1). A segment whose episode ends resets at once with fresh draws from its own
/// random stream, as in the Rust simulator.
#[pyclass(module = "genepi._sim")]
struct Road {
    cfg: EnvConfig,
    seg_cfg: SegmentConfig,
    segments: Vec<Segment>,
    agents: usize,
    actions: Vec<f32>,
    obs: Vec<f32>,
    reward: Vec<f32>,
    terminated: Vec<u8>,
    truncated: Vec<u8>,
    acted: Vec<u8>,
    active: Vec<u8>,
    final_obs: Vec<f32>,
    ended: Vec<u8>,
}

impl Road {
    fn segment(&self, k: usize) -> PyResult<&Segment> {
        self.segments
            .get(k)
            .ok_or_else(|| PyIndexError::new_err(format!("segment {k} (the road has {})", self.segments.len())))
    }

    /// Current observations (zero for slots off the road) and the active mask into the scratch buffers.
    fn gather(&mut self) {
        let n = self.agents;
        self.obs.fill(0.0);
        self.active.fill(0);
        for (s, seg) in self.segments.iter().enumerate() {
            let all = seg.observations();
            for &i in seg.active() {
                let j = s * n + i as usize;
                self.active[j] = 1;
                self.obs[j * OBS_DIM..(j + 1) * OBS_DIM].copy_from_slice(&all[i as usize]);
            }
        }
    }
}

#[pymethods]
impl Road {
    /// Segments of config `config_json` (see `resolve_config`), segment k built with `seeds[k]`
    /// exactly as `Segment::new(config, seeds[k])` in Rust.
    #[new]
    #[pyo3(signature = (config_json, seeds, vehicles=None, scenario=None))]
    fn new(
        py: Python<'_>,
        config_json: &str,
        seeds: Vec<u64>,
        vehicles: Option<usize>,
        scenario: Option<&str>,
    ) -> PyResult<Self> {
        if seeds.is_empty() {
            return Err(PyValueError::new_err("seeds: give one seed per segment (at least one)"));
        }
        let cfg = resolve(py, config_json, vehicles, scenario)?;
        let seg_cfg = cfg.segment();
        let n = seg_cfg.traffic.vehicles;
        if n > MAX_SLOTS || n * seeds.len() > MAX_SLOTS {
            return Err(config_error(
                py,
                "traffic.vehicles",
                &format!("{n} agent slots × {} segments: at most {MAX_SLOTS} slots in one road", seeds.len()),
            ));
        }
        let segments = seeds
            .iter()
            .map(|&s| Segment::new(seg_cfg.clone(), s))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|e| sim_error(py, e))?;
        let agents = seg_cfg.traffic.vehicles;
        let slots = segments.len() * agents;
        Ok(Self {
            cfg,
            seg_cfg,
            agents,
            actions: vec![0.0; agents],
            obs: vec![0.0; slots * OBS_DIM],
            reward: vec![0.0; slots],
            terminated: vec![0; slots],
            truncated: vec![0; slots],
            acted: vec![0; slots],
            active: vec![0; slots],
            final_obs: vec![0.0; slots * OBS_DIM],
            ended: vec![0; segments.len()],
            segments,
        })
    }

    /// Segments on the road.
    #[getter]
    fn segments(&self) -> usize {
        self.segments.len()
    }

    /// Agent slots per segment.
    #[getter]
    fn agents(&self) -> usize {
        self.agents
    }

    /// The full config as JSON text.
    fn config_json(&self) -> PyResult<String> {
        to_json(&self.cfg)
    }

    /// Rebuilds segment `k` from `seed` (a fresh episode, as `Segment::new`).
    fn reset(&mut self, py: Python<'_>, k: usize, seed: u64) -> PyResult<()> {
        self.segment(k)?;
        self.segments[k] = Segment::new(self.seg_cfg.clone(), seed).map_err(|e| sim_error(py, e))?;
        Ok(())
    }

    /// Writes the current observations (`segments × agents × 11`, zero off the road) and active mask.
    fn state(&mut self, py: Python<'_>, obs: PyBuffer<f32>, active: PyBuffer<u8>) -> PyResult<()> {
        self.gather();
        write(py, "obs", &obs, &self.obs)?;
        write(py, "active", &active, &self.active)
    }

    /// One decision of every segment. `actions` holds one value per slot (slots off the road ignored;
    /// outside [−1, 1] clamped and counted; NaN for a slot on the road refused before anything moves).
    /// Writes, per slot: the reward, termination (crash) and truncation (exit, hit from behind, episode
    /// end) of its decision, whether it acted, its observation after the decision (`final_obs`: the
    /// state to bootstrap from), then the observations and active mask of the next step (after any
    /// reset), and per segment whether its episode ended.
    #[allow(clippy::too_many_arguments)]
    fn step(
        &mut self,
        py: Python<'_>,
        actions: PyBuffer<f32>,
        obs: PyBuffer<f32>,
        reward: PyBuffer<f32>,
        terminated: PyBuffer<u8>,
        truncated: PyBuffer<u8>,
        acted: PyBuffer<u8>,
        active: PyBuffer<u8>,
        final_obs: PyBuffer<f32>,
        ended: PyBuffer<u8>,
    ) -> PyResult<()> {
        let n = self.agents;
        let all = read(py, "actions", &actions, self.segments.len() * n)?;
        // Every segment's actions are checked before any segment moves.
        for (s, seg) in self.segments.iter().enumerate() {
            if let Some(&i) = seg.active().iter().find(|&&i| all[s * n + i as usize].is_nan()) {
                return Err(PyValueError::new_err(format!(
                    "actions: segment {s}, agent {i} is on the road and its action is NaN"
                )));
            }
        }
        for (s, seg) in self.segments.iter_mut().enumerate() {
            self.actions.copy_from_slice(&all[s * n..(s + 1) * n]);
            let info = seg.step(&self.actions).map_err(|e| sim_error(py, e))?;
            self.ended[s] = info.episode_ended as u8;
            for (i, o) in seg.outcomes().iter().enumerate() {
                let j = s * n + i;
                self.acted[j] = o.acted as u8;
                self.reward[j] = if o.acted { o.reward } else { 0.0 };
                self.terminated[j] = (o.acted && o.end == End::Terminated) as u8;
                self.truncated[j] = (o.acted && o.end == End::Truncated) as u8;
                let f = &mut self.final_obs[j * OBS_DIM..(j + 1) * OBS_DIM];
                if o.acted {
                    f.copy_from_slice(&o.next_observation);
                } else {
                    f.fill(0.0);
                }
            }
        }
        self.gather();
        write(py, "obs", &obs, &self.obs)?;
        write(py, "reward", &reward, &self.reward)?;
        write(py, "terminated", &terminated, &self.terminated)?;
        write(py, "truncated", &truncated, &self.truncated)?;
        write(py, "acted", &acted, &self.acted)?;
        write(py, "active", &active, &self.active)?;
        write(py, "final_obs", &final_obs, &self.final_obs)?;
        write(py, "ended", &ended, &self.ended)
    }

    /// The IDM driver's action (`[idm]` parameters, its own v* as v0) for every slot on the road, 0 for
    /// the others, as `genepi sim` drives its vehicles.
    fn idm_actions(&self, py: Python<'_>, out: PyBuffer<f32>) -> PyResult<()> {
        let n = self.agents;
        let max_a = self.seg_cfg.road.max_acceleration;
        let mut u = vec![0.0f32; self.segments.len() * n];
        for (s, seg) in self.segments.iter().enumerate() {
            for &i in seg.active() {
                u[s * n + i as usize] = self.cfg.idm.action(seg.driver_state(i as usize), max_a);
            }
        }
        write(py, "out", &out, &u)
    }

    /// Agent slots of segment `k` on the road, front to back.
    fn active(&self, k: usize) -> PyResult<Vec<u32>> {
        Ok(self.segment(k)?.active().to_vec())
    }

    /// Episodes segment `k` has finished (0 during its first).
    fn episode(&self, k: usize) -> PyResult<u64> {
        Ok(self.segment(k)?.episode())
    }

    /// Decisions made in segment `k`'s current episode.
    fn decision(&self, k: usize) -> PyResult<u32> {
        Ok(self.segment(k)?.decision())
    }

    /// Metrics of segment `k`'s last finished episode as JSON text (docs/ROAD.md), or `None`.
    fn last_episode(&self, k: usize) -> PyResult<Option<String>> {
        self.segment(k)?
            .last_episode()
            .map(|m| serde_json::to_string(m).map_err(|e| PyValueError::new_err(e.to_string())))
            .transpose()
    }

    /// Desired speed (m/s) and accepted risk of slot `i` of segment `k` this episode.
    fn motivation(&self, k: usize, i: usize) -> PyResult<(f32, f32)> {
        let seg = self.segment(k)?;
        if i >= seg.agents() {
            return Err(PyIndexError::new_err(format!("agent {i} (segments have {} slots)", seg.agents())));
        }
        Ok(seg.motivation(i))
    }

    /// The physical driver state of slot `i` of segment `k` (meaningful on the road): `(speed,
    /// desired_speed, risk_threshold, zone_speeds (None: empty), leaders ((gap, speed) or None),
    /// speed_limit)`.
    #[allow(clippy::type_complexity)]
    fn driver_state(
        &self,
        k: usize,
        i: usize,
    ) -> PyResult<(f32, f32, f32, Vec<Option<f32>>, Vec<Option<(f32, f32)>>, f32)> {
        let seg = self.segment(k)?;
        if i >= seg.agents() {
            return Err(PyIndexError::new_err(format!("agent {i} (segments have {} slots)", seg.agents())));
        }
        let d = seg.driver_state(i);
        Ok((
            d.speed,
            d.desired_speed,
            d.risk_threshold,
            d.zone_speeds.to_vec(),
            d.leaders.iter().map(|l| l.map(|l| (l.gap, l.speed))).collect(),
            d.speed_limit,
        ))
    }

    /// Vehicles on segment `k`, front to back, scripted ones included: `(slot, x_m, speed,
    /// acceleration, evaluated_risk or None, desired_speed, risk_threshold, scripted kind or None)`.
    #[allow(clippy::type_complexity)]
    fn vehicles(&self, k: usize) -> PyResult<Vec<(u32, f32, f32, f32, Option<f32>, f32, f32, Option<&'static str>)>> {
        Ok(self
            .segment(k)?
            .vehicles()
            .map(|v| {
                (
                    v.agent,
                    v.x,
                    v.speed,
                    v.acceleration,
                    v.evaluated_risk,
                    v.desired_speed,
                    v.risk_threshold,
                    v.scripted.map(|s| s.name()),
                )
            })
            .collect())
    }

    /// Bounds of every observation feature on this road: `(low, high)`, 11 floats each.
    fn observation_bounds(&self) -> (Vec<f32>, Vec<f32>) {
        let (low, high) = genepi_sim::observation_bounds(&self.seg_cfg);
        (low.to_vec(), high.to_vec())
    }
}

/// The genepi road for Python (`genepi._sim`).
#[pymodule]
fn _sim(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("OBS_DIM", OBS_DIM)?;
    m.add("ZONES", ZONES)?;
    m.add("LEADERS", LEADERS)?;
    m.add("OBSERVATION_LAYOUT", OBSERVATION_LAYOUT)?;
    m.add_class::<Road>()?;
    m.add_function(wrap_pyfunction!(resolve_config, m)?)?;
    m.add_function(wrap_pyfunction!(default_config, m)?)?;
    m.add_function(wrap_pyfunction!(scenarios, m)?)?;
    m.add_function(wrap_pyfunction!(features, m)?)?;
    m.add_function(wrap_pyfunction!(monotone_signs, m)?)?;
    m.add_function(wrap_pyfunction!(zone_speeds, m)?)?;
    m.add_function(wrap_pyfunction!(observe_one, m)?)?;
    m.add_function(wrap_pyfunction!(observe_batch, m)?)?;
    Ok(())
}
