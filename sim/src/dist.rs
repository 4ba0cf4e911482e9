//! Distributions as data: what a config file says about motivations and entry draws.

use crate::error::{Error, Result};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Normal draws are truncated to this many standard deviations, so that a distribution's support is
/// known exactly and a config can be checked up front (a draw beyond 5 σ has probability 6e-7).
pub const NORMAL_TRUNCATION_SIGMAS: f64 = 5.0;

/// A distribution of one scalar, drawn once per agent per episode.
///
/// In TOML: `{ kind = "uniform", low = 1.0, high = 2.0 }`, `{ kind = "normal", mean = 1.0, std = 0.03 }`,
/// `{ kind = "fixed", value = 1.5 }`, `{ kind = "per_agent", values = [2.0, 1.8] }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Dist {
    /// Always `value`.
    Fixed {
        /// The value.
        value: f64,
    },
    /// Uniform on `[low, high]`.
    Uniform {
        /// Lower bound.
        low: f64,
        /// Upper bound.
        high: f64,
    },
    /// Normal, truncated at ±5 σ and optionally clipped to `[min, max]`.
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation (0 gives the mean).
        std: f64,
        /// Optional lower clip.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        min: Option<f64>,
        /// Optional upper clip.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        max: Option<f64>,
    },
    /// One value per agent slot, for scripted experiments; its length must be the number of vehicles.
    PerAgent {
        /// Agent `k` gets `values[k]`.
        values: Vec<f64>,
    },
}

impl Dist {
    /// Uniform on `[low, high]`.
    pub fn uniform(low: f64, high: f64) -> Self {
        Dist::Uniform { low, high }
    }

    /// Normal with mean and standard deviation, unclipped.
    pub fn normal(mean: f64, std: f64) -> Self {
        Dist::Normal { mean, std, min: None, max: None }
    }

    /// Always `value`.
    pub fn fixed(value: f64) -> Self {
        Dist::Fixed { value }
    }

    /// One draw for agent slot `agent`.
    pub fn sample<R: Rng + ?Sized>(&self, agent: usize, rng: &mut R) -> f64 {
        match self {
            Dist::Fixed { value } => *value,
            Dist::Uniform { low, high } => {
                if low == high {
                    *low
                } else {
                    rng.random_range(*low..=*high)
                }
            }
            Dist::Normal { mean, std, min, max } => {
                let z: f64 = rng.sample(StandardNormal);
                let z = z.clamp(-NORMAL_TRUNCATION_SIGMAS, NORMAL_TRUNCATION_SIGMAS);
                let mut v = mean + std * z;
                if let Some(lo) = min {
                    v = v.max(*lo);
                }
                if let Some(hi) = max {
                    v = v.min(*hi);
                }
                v
            }
            Dist::PerAgent { values } => values[agent % values.len()],
        }
    }

    /// The smallest and largest value a draw can take.
    pub fn support(&self) -> (f64, f64) {
        match self {
            Dist::Fixed { value } => (*value, *value),
            Dist::Uniform { low, high } => (*low, *high),
            Dist::Normal { mean, std, min, max } => {
                let lo = mean - NORMAL_TRUNCATION_SIGMAS * std;
                let hi = mean + NORMAL_TRUNCATION_SIGMAS * std;
                let lo = min.map_or(lo, |m| lo.max(m));
                let hi = max.map_or(hi, |m| hi.min(m));
                (lo.min(hi), hi)
            }
            Dist::PerAgent { values } => {
                values.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(*v), hi.max(*v)))
            }
        }
    }

    /// Checks the parameters; `vehicles` is the number of agent slots (for `per_agent`).
    pub fn validate(&self, field: &str, vehicles: usize) -> Result<()> {
        let finite = |name: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(Error::config(format!("{field}.{name}"), format!("{v} is not a finite number")))
            }
        };
        match self {
            Dist::Fixed { value } => finite("value", *value),
            Dist::Uniform { low, high } => {
                finite("low", *low)?;
                finite("high", *high)?;
                if low > high {
                    return Err(Error::config(field, format!("low {low} is above high {high}")));
                }
                Ok(())
            }
            Dist::Normal { mean, std, min, max } => {
                finite("mean", *mean)?;
                finite("std", *std)?;
                if *std < 0.0 {
                    return Err(Error::config(format!("{field}.std"), format!("{std} is negative")));
                }
                if let Some(m) = min {
                    finite("min", *m)?;
                }
                if let Some(m) = max {
                    finite("max", *m)?;
                }
                if let (Some(lo), Some(hi)) = (min, max)
                    && lo > hi
                {
                    return Err(Error::config(field, format!("min {lo} is above max {hi}")));
                }
                Ok(())
            }
            Dist::PerAgent { values } => {
                if values.is_empty() {
                    return Err(Error::config(format!("{field}.values"), "the per-agent list is empty"));
                }
                if values.len() != vehicles {
                    return Err(Error::config(
                        format!("{field}.values"),
                        format!("has {} values for {vehicles} vehicles", values.len()),
                    ));
                }
                for (i, v) in values.iter().enumerate() {
                    finite(&format!("values[{i}]"), *v)?;
                }
                Ok(())
            }
        }
    }

    /// Checks the parameters and that every draw lies in `[lo, hi]`.
    pub fn validate_within(&self, field: &str, vehicles: usize, lo: f64, hi: f64) -> Result<()> {
        self.validate(field, vehicles)?;
        let (a, b) = self.support();
        if a < lo || b > hi {
            return Err(Error::config(
                field,
                format!("draws can range over [{a}, {b}], which leaves the allowed [{lo}, {hi}]"),
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn draws_stay_in_the_support() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for d in [
            Dist::uniform(1.0, 2.0),
            Dist::normal(1.0, 0.03),
            Dist::Normal { mean: 0.0, std: 1.0, min: Some(-0.5), max: Some(0.5) },
            Dist::fixed(1.5),
            Dist::PerAgent { values: vec![2.0, 1.8, 1.6] },
        ] {
            let (lo, hi) = d.support();
            for k in 0..2000 {
                let v = d.sample(k % 3, &mut rng);
                assert!(v >= lo && v <= hi, "{d:?} drew {v} outside [{lo}, {hi}]");
            }
        }
    }

    #[test]
    fn normal_moments_match() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let d = Dist::normal(1.0, 0.03);
        let n = 20_000;
        let xs: Vec<f64> = (0..n).map(|k| d.sample(k, &mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!((mean - 1.0).abs() < 0.002, "mean {mean}");
        assert!((var.sqrt() - 0.03).abs() < 0.002, "std {}", var.sqrt());
    }

    #[test]
    fn bad_parameters_are_refused_with_the_field() {
        let cases = [
            (Dist::normal(f64::NAN, 1.0), "x.mean"),
            (Dist::normal(1.0, -0.1), "x.std"),
            (Dist::normal(1.0, f64::NAN), "x.std"),
            (Dist::uniform(2.0, 1.0), "x"),
            (Dist::PerAgent { values: vec![] }, "x.values"),
            (Dist::PerAgent { values: vec![1.0, 2.0] }, "x.values"),
            (Dist::fixed(f64::INFINITY), "x.value"),
        ];
        for (d, field) in cases {
            match d.validate("x", 3) {
                Err(Error::Config { field: f, .. }) => assert_eq!(f, field, "{d:?}"),
                other => panic!("{d:?} gave {other:?}"),
            }
        }
        assert!(Dist::uniform(1.0, 2.0).validate_within("x", 1, 0.5, 3.0).is_ok());
        assert!(Dist::uniform(-1.0, 2.0).validate_within("x", 1, 0.0, 3.0).is_err());
    }

    #[test]
    fn toml_form() {
        #[derive(Deserialize)]
        struct W {
            d: Dist,
        }
        let w: W = toml::from_str("d = { kind = \"uniform\", low = 1.0, high = 2.0 }").unwrap();
        assert_eq!(w.d, Dist::uniform(1.0, 2.0));
        let w: W = toml::from_str("d = { kind = \"per_agent\", values = [2.0, 1.8] }").unwrap();
        assert_eq!(w.d, Dist::PerAgent { values: vec![2.0, 1.8] });
    }
}
