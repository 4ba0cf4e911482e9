//! Who drives: the motivations of a measured population.

use crate::error::Error;
use genepi_sim::{Dist, MotivationConfig};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::str::FromStr;

/// A population of drivers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(into = "String", try_from = "String")]
pub enum Population {
    /// δ and v* drawn as in training (the road config's `[motivation]`): heterogeneous.
    Mixed,
    /// Every driver accepts this risk δ; v* drawn as in training, the same draws as `Mixed` for the same
    /// seed, so that a comparison isolates the accepted risk.
    Delta(f32),
}

impl Population {
    /// The populations `genepi traffic` measures by default: mixed, every δ = 1, every δ = 2.
    pub const DEFAULT: [Population; 3] = [Population::Mixed, Population::Delta(1.0), Population::Delta(2.0)];

    /// The motivations of this population on a road whose training motivations are `trained`.
    pub fn motivation(self, trained: &MotivationConfig) -> MotivationConfig {
        match self {
            Population::Mixed => trained.clone(),
            Population::Delta(d) => MotivationConfig { risk_threshold: Dist::fixed(d as f64), ..trained.clone() },
        }
    }
}

impl fmt::Display for Population {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Population::Mixed => f.write_str("mixed"),
            Population::Delta(d) => write!(f, "delta={d}"),
        }
    }
}

impl From<Population> for String {
    fn from(p: Population) -> String {
        p.to_string()
    }
}

impl FromStr for Population {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        if s == "mixed" {
            return Ok(Population::Mixed);
        }
        let value = s.strip_prefix("delta=").ok_or_else(|| {
            Error::config("population", format!("{s:?}: expected `mixed` or `delta=X` (every driver δ = X)"))
        })?;
        match value.parse::<f32>() {
            Ok(d) if d.is_finite() && d > 0.0 => Ok(Population::Delta(d)),
            _ => Err(Error::config("population", format!("{s:?}: δ must be a positive number"))),
        }
    }
}

impl TryFrom<String> for Population {
    type Error = Error;

    fn try_from(s: String) -> Result<Self, Error> {
        s.parse()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_bad_ones_are_refused() {
        for p in Population::DEFAULT.into_iter().chain([Population::Delta(1.5)]) {
            assert_eq!(p.to_string().parse::<Population>().unwrap(), p);
        }
        assert!("delta=-1".parse::<Population>().is_err());
        assert!("homogeneous".parse::<Population>().is_err());
        let m = Population::Delta(2.0).motivation(&MotivationConfig::default());
        assert_eq!(m.risk_threshold, Dist::fixed(2.0));
        assert_eq!(m.desired_speed_factor, MotivationConfig::default().desired_speed_factor);
    }
}
