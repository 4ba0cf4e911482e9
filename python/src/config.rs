//! Configs from Python: JSON text checked field by field against the Rust serde types (unknown names
//! and values of the wrong kind refused with their dotted path), completed with the defaults, scenarios
//! applied, `validate()` called; errors as `genepi.ConfigError` naming the field.

use genepi_sim::{
    Dist, EpisodeConfig, Idm, MotivationConfig, ObservationConfig, RewardConfig, RoadConfig, Scenario, SegmentConfig,
    TrafficConfig,
};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The sections a Python road reads: the segment's (`[road]`, `[episode]`, `[traffic]`, `[motivation]`,
/// `[reward]`, `[observation]`, as in a run's `config.toml`) and the IDM drivers' (`[idm]`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub(crate) struct EnvConfig {
    pub(crate) road: RoadConfig,
    pub(crate) episode: EpisodeConfig,
    pub(crate) traffic: TrafficConfig,
    pub(crate) motivation: MotivationConfig,
    pub(crate) reward: RewardConfig,
    pub(crate) observation: ObservationConfig,
    pub(crate) idm: Idm,
}

impl EnvConfig {
    pub(crate) fn segment(&self) -> SegmentConfig {
        SegmentConfig {
            road: self.road.clone(),
            episode: self.episode.clone(),
            traffic: self.traffic.clone(),
            motivation: self.motivation.clone(),
            reward: self.reward.clone(),
            observation: self.observation,
        }
    }

    pub(crate) fn set_segment(&mut self, s: SegmentConfig) {
        self.road = s.road;
        self.episode = s.episode;
        self.traffic = s.traffic;
        self.motivation = s.motivation;
        self.reward = s.reward;
        self.observation = s.observation;
    }
}

/// `genepi.ConfigError(message, field)`, a `ValueError` naming the field.
pub(crate) fn config_error(py: Python<'_>, field: &str, problem: &str) -> PyErr {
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

pub(crate) fn sim_error(py: Python<'_>, e: genepi_sim::Error) -> PyErr {
    match e {
        genepi_sim::Error::Config { field, problem } => config_error(py, &field, &problem),
        other => PyValueError::new_err(other.to_string()),
    }
}

pub(crate) fn join(path: &str, key: &str) -> String {
    if path.is_empty() { key.to_owned() } else { format!("{path}.{key}") }
}

pub(crate) fn what(v: &Value) -> &'static str {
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
pub(crate) fn check_tree(path: &str, given: &Value, default: &Value) -> Result<(), (String, String)> {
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

pub(crate) fn positive(py: Python<'_>, field: &str, v: f32) -> PyResult<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(config_error(py, field, &format!("{v} must be a positive number")))
    }
}

/// Parses, completes and checks a config: JSON text of a table with any of the sections of
/// [`EnvConfig`]; `vehicles` overrides `traffic.vehicles`; `scenario` (a shipped scenario's name) turns
/// the road into that scenario's.
pub(crate) fn resolve(
    py: Python<'_>,
    json: &str,
    vehicles: Option<usize>,
    scenario: Option<&str>,
) -> PyResult<EnvConfig> {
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

pub(crate) fn to_json(cfg: &EnvConfig) -> PyResult<String> {
    serde_json::to_string(cfg).map_err(|e| PyValueError::new_err(e.to_string()))
}

/// The full config (every default filled in) of `config_json` as JSON text, after the same checks as
/// [`Road`]: `vehicles` overrides `traffic.vehicles`, `scenario` names a shipped scenario.
#[pyfunction]
#[pyo3(signature = (config_json, vehicles=None, scenario=None))]
pub(crate) fn resolve_config(
    py: Python<'_>,
    config_json: &str,
    vehicles: Option<usize>,
    scenario: Option<&str>,
) -> PyResult<String> {
    to_json(&resolve(py, config_json, vehicles, scenario)?)
}

/// The default config as JSON text.
#[pyfunction]
pub(crate) fn default_config() -> PyResult<String> {
    to_json(&EnvConfig::default())
}

/// Names of the shipped scenarios.
#[pyfunction]
pub(crate) fn scenarios() -> Vec<&'static str> {
    Scenario::ALL.iter().map(|s| s.name()).collect()
}
