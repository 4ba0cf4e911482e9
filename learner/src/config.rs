//! The learner's hyper-parameters (D4PG.md), one documented default each.

use crate::error::{Error, Result};
use genepi_policy::Sharing;
use serde::{Deserialize, Serialize};

/// D4PG learner settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LearnerConfig {
    /// Transitions per learner step (paper: 64).
    pub batch_size: usize,
    /// Adam learning rate; `None` takes the paper's 1e-3 for `shared` and 3e-4 for `individual`.
    pub learning_rate: Option<f64>,
    /// Adam β1.
    pub adam_beta1: f64,
    /// Adam β2.
    pub adam_beta2: f64,
    /// Adam ε.
    pub adam_epsilon: f64,
    /// Each network's gradients are scaled down to this global norm (Acme: 40).
    pub max_grad_norm: f64,
    /// Hard target copies every this many steps of a policy (Acme: 100).
    pub target_update_period: u64,
    /// Soft target updates `θ' ← (1 − τ)θ' + τθ` every step instead of hard copies, when set.
    pub target_tau: Option<f64>,
    /// λ of the actor's pre-tanh penalty `λ·mean(p²)`; without it the tanh head saturates (D4PG.md).
    pub pre_tanh_penalty: f64,
    /// CPU threads for the learner's tensor work (one is fastest for these sizes on 2 cores).
    pub threads: usize,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            batch_size: 64,
            learning_rate: None,
            adam_beta1: 0.9,
            adam_beta2: 0.999,
            adam_epsilon: 1e-8,
            max_grad_norm: 40.0,
            target_update_period: 100,
            target_tau: None,
            pre_tanh_penalty: 1e-2,
            threads: 1,
        }
    }
}

impl LearnerConfig {
    /// The learning rate in effect for `sharing`.
    pub fn learning_rate_for(&self, sharing: Sharing) -> f64 {
        self.learning_rate.unwrap_or(match sharing {
            Sharing::Shared => 1e-3,
            Sharing::Individual => 3e-4,
        })
    }

    /// Refuses values that cannot train.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, problem: String| Err(Error::Config { field: field.into(), problem });
        if self.batch_size == 0 {
            return bad("batch_size", "must be at least 1".into());
        }
        if let Some(lr) = self.learning_rate
            && !(lr.is_finite() && lr > 0.0)
        {
            return bad("learning_rate", format!("{lr} must be a positive number"));
        }
        for (f, v) in [("adam_beta1", self.adam_beta1), ("adam_beta2", self.adam_beta2)] {
            if !(0.0..1.0).contains(&v) {
                return bad(f, format!("{v} must be in [0, 1)"));
            }
        }
        if !(self.adam_epsilon.is_finite() && self.adam_epsilon > 0.0) {
            return bad("adam_epsilon", format!("{} must be positive", self.adam_epsilon));
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return bad("max_grad_norm", format!("{} must be positive", self.max_grad_norm));
        }
        if self.target_update_period == 0 {
            return bad("target_update_period", "must be at least 1".into());
        }
        if let Some(t) = self.target_tau
            && !(t > 0.0 && t <= 1.0)
        {
            return bad("target_tau", format!("{t} must be in (0, 1]"));
        }
        if !(self.pre_tanh_penalty.is_finite() && self.pre_tanh_penalty >= 0.0) {
            return bad("pre_tanh_penalty", format!("{} must be ≥ 0", self.pre_tanh_penalty));
        }
        if self.threads == 0 {
            return bad("threads", "must be at least 1".into());
        }
        Ok(())
    }
}
