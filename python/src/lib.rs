//! `genepi._sim`: the genepi road for Python, the extension module of the `genepi` distribution.
//!
//! Thin bindings over `genepi-sim`: configs arrive as JSON text (the Python side turns a dict or a TOML
//! file into it), are checked field by field against the same serde types as the Rust side (unknown
//! names refused, `validate()` called) and build the same [`Segment`]s from the same seeds. A [`Road`]
//! holds many segments of one config and steps them all from one buffer of actions per call, writing
//! observations, rewards, ends and masks into buffers the caller owns (numpy arrays), so that a step
//! allocates nothing. Errors are Python exceptions naming the field, never panics.

//!
//! # Layout
//! - [`config`]: configs from JSON text, checked by field.
//! - [`observe`]: driver states and observations, one or a buffer of many.
//! - [`road`]: [`Road`], the vectorised road.

mod config;
mod observe;
mod road;

use config::{default_config, resolve_config, scenarios};
use genepi_sim::{LEADERS, OBS_DIM, OBSERVATION_LAYOUT, ZONES};
use observe::{features, monotone_signs, observe_batch, observe_one, zone_speeds};
use pyo3::prelude::*;
use road::Road;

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
