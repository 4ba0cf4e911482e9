//! [`Road`]: many segments of one config stepped together, writing into buffers the caller owns.

use crate::config::{EnvConfig, config_error, resolve, sim_error, to_json};
use crate::observe::{read, write};
use genepi_sim::{End, OBS_DIM, Segment, SegmentConfig};
use pyo3::buffer::PyBuffer;
use pyo3::exceptions::{PyIndexError, PyValueError};
use pyo3::prelude::*;

/// Most agent slots one [`Road`] holds (all its segments together): far beyond any run's, and small
/// enough that building one cannot exhaust memory by a typo.
pub(crate) const MAX_SLOTS: usize = 10_000_000;

/// Many segments of one config, stepped together: the vectorised road behind `genepi.env`.
///
/// Buffers are flat, C order: `segments × agents` for per-slot values, `× 11` for observations; masks
/// are `uint8` (0 or 1). A segment whose episode ends resets at once with fresh draws from its own
/// random stream, as in the Rust simulator.
#[pyclass(module = "genepi._sim")]
pub(crate) struct Road {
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
    pub(crate) fn segment(&self, k: usize) -> PyResult<&Segment> {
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
