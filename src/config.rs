//! The run configuration: one TOML file whose sections are the typed configs of each part.
//!
//! ```toml
//! [road]
//! length_m = 2000.0
//! [traffic]
//! vehicles = 10
//! [motivation]
//! risk_threshold = { kind = "uniform", low = 1.0, high = 2.0 }
//! ```
//! Every section and field is optional (defaults of ROAD.md and D4PG.md); unknown names are refused.

use anyhow::{Context, Result};
use genepi_sim::{EpisodeConfig, Idm, MotivationConfig, RoadConfig, SegmentConfig, TrafficConfig};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Everything a run reads from its TOML file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Geometry and kinematics.
    pub road: RoadConfig,
    /// Episode ends.
    pub episode: EpisodeConfig,
    /// Vehicles and entry.
    pub traffic: TrafficConfig,
    /// Intrinsic motivations.
    pub motivation: MotivationConfig,
    /// The IDM reference driver.
    pub idm: Idm,
}

impl Config {
    /// Reads and parses a TOML file (not yet validated).
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading config {}", path.display()))?;
        toml::from_str(&text).with_context(|| format!("parsing config {}", path.display()))
    }

    /// The file's config, or the defaults without a file.
    pub fn load_or_default(path: Option<&Path>) -> Result<Self> {
        path.map_or_else(|| Ok(Self::default()), Self::load)
    }

    /// The segment the road sections describe.
    pub fn segment(&self) -> SegmentConfig {
        SegmentConfig {
            road: self.road.clone(),
            episode: self.episode.clone(),
            traffic: self.traffic.clone(),
            motivation: self.motivation.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_are_optional_and_unknown_names_refused() {
        let c: Config = toml::from_str("[traffic]\nvehicles = 30\n").unwrap();
        assert_eq!(c.segment().traffic.vehicles, 30);
        assert_eq!(c.road, RoadConfig::default());
        assert!(toml::from_str::<Config>("[trafic]\nvehicles = 30\n").is_err());
        let text = toml::to_string(&Config::default()).unwrap();
        assert_eq!(toml::from_str::<Config>(&text).unwrap(), Config::default());
    }
}
