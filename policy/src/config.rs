//! Network and support configuration (docs/ALGORITHM.md).

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// Shapes of the D2RL actor and distributional critic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NetworkConfig {
    /// Floats per observation.
    pub observation_dim: usize,
    /// Floats per action.
    pub action_dim: usize,
    /// Units per hidden layer.
    pub hidden: usize,
    /// Hidden layers; the raw input is concatenated to the input of every one after the first (D2RL).
    pub layers: usize,
    /// Atoms of the critic's categorical support.
    pub atoms: usize,
    /// Smallest atom: low enough for the collision penalty (−10 − 0.2 × closing speed, docs/ROAD.md) after a
    /// few decisions at −1.
    pub v_min: f32,
    /// Largest atom.
    pub v_max: f32,
    /// The actor's output layer starts uniform in ±this (near zero, as Acme's D4PG policy head), so that
    /// the untrained policy keeps its speed rather than braking or flooring it.
    pub actor_output_init: f32,
    /// A monotone actor (docs/ALGORITHM.md, "The monotone actor"): one sign per observation feature, `1`
    /// (the action never falls as it grows), `-1` (never rises) or `0` (free: the motivations); the
    /// observation layout's signs ([`genepi_sim::Layout::monotone_signs`], layout 3's by default). Empty:
    /// the paper's unconstrained D2RL actor (the `paper` profile).
    pub monotone_inputs: Vec<i8>,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            observation_dim: 11,
            action_dim: 1,
            hidden: 256,
            layers: 4,
            atoms: 51,
            v_min: -20.0,
            v_max: 7.0,
            actor_output_init: 1e-3,
            monotone_inputs: default_monotone_inputs(),
        }
    }
}

/// The default monotone actor's signs: layout 3's (`genepi_sim::Layout::monotone_signs`) on every
/// feature built from gaps and speeds, the two motivations (v*, δ) free.
pub fn default_monotone_inputs() -> Vec<i8> {
    let mut s = genepi_sim::Layout::DEFAULT.monotone_signs().map(|s| s.to_vec()).unwrap_or_default();
    for m in s.iter_mut().skip(9) {
        *m = 0;
    }
    s
}

impl NetworkConfig {
    /// Refuses shapes that cannot build a network.
    pub fn validate(&self) -> Result<()> {
        let at_least = |field: &str, v: usize, min: usize| {
            if v >= min {
                Ok(())
            } else {
                Err(Error::Config { field: field.into(), problem: format!("{v} is below {min}") })
            }
        };
        at_least("observation_dim", self.observation_dim, 1)?;
        at_least("action_dim", self.action_dim, 1)?;
        at_least("hidden", self.hidden, 1)?;
        at_least("layers", self.layers, 1)?;
        at_least("atoms", self.atoms, 2)?;
        if !(self.v_min.is_finite() && self.v_max.is_finite() && self.v_min < self.v_max) {
            return Err(Error::Config {
                field: "v_min".into(),
                problem: format!("the support [{}, {}] must be finite and non-empty", self.v_min, self.v_max),
            });
        }
        if !(self.actor_output_init.is_finite() && self.actor_output_init >= 0.0) {
            return Err(Error::Config { field: "actor_output_init".into(), problem: "must be ≥ 0".into() });
        }
        let m = &self.monotone_inputs;
        if !m.is_empty() {
            let problem = if m.len() != self.observation_dim {
                Some(format!("{} signs for {} observation features", m.len(), self.observation_dim))
            } else if let Some(s) = m.iter().find(|s| !(-1..=1).contains(*s)) {
                Some(format!("sign {s}: each must be 1, -1 or 0"))
            } else if m.iter().all(|&s| s == 0) {
                Some("every feature is free: use [] for an unconstrained actor".into())
            } else {
                None
            };
            if let Some(problem) = problem {
                return Err(Error::Config { field: "monotone_inputs".into(), problem });
            }
        }
        Ok(())
    }

    /// Whether the actor is monotone (constrained weights, mixed activations).
    pub fn monotone(&self) -> bool {
        !self.monotone_inputs.is_empty()
    }

    /// Parameters of one actor.
    pub fn actor_parameters(&self) -> usize {
        dense_parameters(self.observation_dim, self.hidden, self.layers, self.action_dim)
    }

    /// Parameters of one critic.
    pub fn critic_parameters(&self) -> usize {
        dense_parameters(self.observation_dim + self.action_dim, self.hidden, self.layers, self.atoms)
    }
}

fn dense_parameters(input: usize, hidden: usize, layers: usize, output: usize) -> usize {
    let first = input * hidden + hidden;
    let rest = (layers - 1) * ((hidden + input) * hidden + hidden);
    first + rest + hidden * output + output
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parameter_counts() {
        let c = NetworkConfig::default();
        // 11→256, 3 × (267→256), 256→1; the critic on 12 inputs with 51 logits.
        assert_eq!(c.actor_parameters(), 11 * 256 + 256 + 3 * (267 * 256 + 256) + 257);
        assert_eq!(c.critic_parameters(), 12 * 256 + 256 + 3 * (268 * 256 + 256) + 256 * 51 + 51);
        assert!(NetworkConfig { atoms: 1, ..c.clone() }.validate().is_err());
        assert!(NetworkConfig { v_min: 7.0, ..c.clone() }.validate().is_err());
        let field = |c: NetworkConfig| match c.validate() {
            Err(Error::Config { field, .. }) => field,
            other => panic!("{other:?}"),
        };
        assert_eq!(field(NetworkConfig { monotone_inputs: vec![1; 10], ..c.clone() }), "monotone_inputs");
        assert_eq!(field(NetworkConfig { monotone_inputs: vec![2; 11], ..c.clone() }), "monotone_inputs");
        assert_eq!(field(NetworkConfig { monotone_inputs: vec![0; 11], ..c.clone() }), "monotone_inputs");
        assert!(c.monotone() && !NetworkConfig { monotone_inputs: vec![], ..c }.monotone());
    }
}
