//! The learner's hyper-parameters (docs/ALGORITHM.md), one documented default each.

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
    /// λ of the actor's pre-tanh penalty `λ·mean(p²)`; without it the tanh head saturates (docs/ALGORITHM.md).
    pub pre_tanh_penalty: f64,
    /// CPU threads of the learner's step: with the fused step, 2 runs its critic half and its actor
    /// half side by side (docs/BENCHMARKS.md, "Learner"), 1 runs them one after the other. Unset:
    /// [`LearnerConfig::threads`] (2 where the machine has two cores).
    pub threads: Option<usize>,
    /// The fused step (hand-written backward passes into preallocated buffers, `fused.rs`); `false`
    /// runs the reference step on candle's autograd, which computes the same gradients more slowly.
    pub fused: bool,
    /// An optional monotonicity prior of the actor (off by default: measured, it did not lower the
    /// driving test's violations and it slowed convergence; docs/EXPERIMENTS.md).
    pub monotonicity: Option<MonotonicityConfig>,
}

/// The actor's monotonicity prior: all else fixed, a shorter gap or a slower leader must not give a
/// higher action. Each step, the batch's observations that have a leader are moved in feature space
/// towards "closer" (inverse headway and inverse TTC scaled up, as a shorter gap does) and towards
/// "slower leader" (inverse TTC raised), clipped as the observation clips them, and the actor pays
/// `weight × mean(relu(π(o′) − π(o)))` with π(o) held fixed. The feature indices and clips are those of
/// the road's observation (docs/ROAD.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonotonicityConfig {
    /// Weight of the penalty in the actor loss.
    pub weight: f64,
    /// Index of the inverse time headway to leader 1 in the observation.
    pub ithw_feature: usize,
    /// Index of the inverse time to collision to leader 1.
    pub ittc_feature: usize,
    /// The observation clips the inverse headway to [0, this].
    pub ithw_clip: f32,
    /// The observation clips the inverse TTC to [−this, this].
    pub ittc_clip: f32,
    /// "Closer": both inverse features times this (a gap shorter by 1 − 1/factor).
    pub gap_factor: f32,
    /// "Slower leader": the inverse TTC plus this, 1/s.
    pub ittc_step: f32,
    /// Observations drawn uniformly over the road's observation box each step and held to the same prior,
    /// so that it also holds in states the replay never shows (a car 2 m ahead pulling away at 10 m/s).
    pub random_states: usize,
}

impl Default for MonotonicityConfig {
    fn default() -> Self {
        Self {
            weight: 2.0,
            ithw_feature: 5,
            ittc_feature: 6,
            ithw_clip: 5.0,
            ittc_clip: 5.0,
            gap_factor: 1.25,
            ittc_step: 0.1,
            random_states: 64,
        }
    }
}

impl MonotonicityConfig {
    /// `n` observations of the road's layout (docs/ROAD.md; 11 floats) drawn uniformly over the box its
    /// features span: speeds up to 1.2 × the limit, inverse headways in [0, clip] with the inverse TTC in
    /// [−clip, ithw] (a leader never drives backwards), a second leader in 70 % of them, v* in
    /// [0.85, 1.15] × the limit and δ in [0.8, 3.2] (beyond the trained [1, 2]).
    pub fn random_observations(&self, n: usize, rng: &mut impl rand::Rng) -> Vec<f32> {
        let (hc, tc) = (self.ithw_clip, self.ittc_clip);
        let mut out = Vec::with_capacity(n * 11);
        for _ in 0..n {
            out.push(rng.random_range(0.0..1.2));
            for _ in 0..4 {
                out.push(rng.random_range(0.0..1.2));
            }
            let h1: f32 = rng.random_range(1e-3..hc);
            out.extend([h1, rng.random_range(-tc..h1.min(tc))]);
            if rng.random_bool(0.7) {
                let h2: f32 = rng.random_range(1e-3..hc);
                out.extend([h2, rng.random_range(-tc..h2.min(tc))]);
            } else {
                out.extend([0.0, 0.0]);
            }
            out.push(rng.random_range(0.85..1.15));
            out.push(rng.random_range(0.8..3.2));
        }
        out
    }

    /// The states one step holds to the prior, for a batch of observations `obs` (`[b, dim]`): the
    /// batch's rows followed by [`MonotonicityConfig::random_states`] random ones (road layout, 11
    /// floats, only), and their perturbed copies ([`MonotonicityConfig::perturb`]).
    pub fn states(&self, obs: &[f32], dim: usize, rng: &mut impl rand::Rng) -> Result<PriorStates> {
        if self.ithw_feature.max(self.ittc_feature) >= dim {
            return Err(Error::Config {
                field: "monotonicity.ithw_feature / ittc_feature".into(),
                problem: format!(
                    "features {} and {} lie beyond the {dim} observation floats",
                    self.ithw_feature, self.ittc_feature
                ),
            });
        }
        let extra = if dim == 11 { self.random_states } else { 0 };
        let mut here = obs.to_vec();
        here.extend(self.random_observations(extra, rng));
        let (moved, rows) = self.perturb(&here, dim);
        Ok(PriorStates { here, extra, moved, rows })
    }

    /// The perturbed copies of the rows of `obs` (`[n, dim]`, row-major) that have a leader: for each,
    /// its "closer" copy then its "slower leader" copy. Returns them and the source row of each.
    pub fn perturb(&self, obs: &[f32], dim: usize) -> (Vec<f32>, Vec<u32>) {
        let (h, t) = (self.ithw_feature, self.ittc_feature);
        let mut out = Vec::new();
        let mut rows = Vec::new();
        for (k, o) in obs.chunks_exact(dim).enumerate() {
            if o[h] <= 0.0 {
                continue;
            }
            let mut closer = o.to_vec();
            closer[h] = (o[h] * self.gap_factor).min(self.ithw_clip);
            closer[t] = (o[t] * self.gap_factor).clamp(-self.ittc_clip, self.ittc_clip);
            let mut slower = o.to_vec();
            slower[t] = (o[t] + self.ittc_step).min(self.ittc_clip);
            out.extend_from_slice(&closer);
            out.extend_from_slice(&slower);
            rows.extend([k as u32, k as u32]);
        }
        (out, rows)
    }
}

/// What [`MonotonicityConfig::states`] draws for one step.
#[derive(Debug, Clone, PartialEq)]
pub struct PriorStates {
    /// The batch's observations, then `extra` random ones (row-major).
    pub here: Vec<f32>,
    /// Random states after the batch's rows.
    pub extra: usize,
    /// The perturbed copies (row-major), two per row of `here` that has a leader.
    pub moved: Vec<f32>,
    /// The row of `here` each copy comes from.
    pub rows: Vec<u32>,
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
            threads: None,
            fused: true,
            monotonicity: None,
        }
    }
}

impl LearnerConfig {
    /// The threads in effect: the configured number, else 2 on a machine with two cores or more
    /// (measured faster both alone and inside `genepi train`, where the actors share its cores:
    /// docs/BENCHMARKS.md, "Learner"), else 1.
    pub fn threads(&self) -> usize {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        self.threads.unwrap_or(cores.min(2))
    }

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
        if self.threads == Some(0) {
            return bad("threads", "must be at least 1".into());
        }
        if let Some(m) = &self.monotonicity {
            if !(m.weight.is_finite() && m.weight >= 0.0) {
                return bad("monotonicity.weight", format!("{} must be ≥ 0", m.weight));
            }
            if m.ithw_feature == m.ittc_feature {
                return bad("monotonicity.ittc_feature", "must differ from ithw_feature".into());
            }
            if !(m.gap_factor.is_finite() && m.gap_factor > 1.0) {
                return bad("monotonicity.gap_factor", format!("{} must be above 1", m.gap_factor));
            }
            for (f, v) in [("monotonicity.ittc_step", m.ittc_step), ("monotonicity.ithw_clip", m.ithw_clip)] {
                if !(v.is_finite() && v > 0.0) {
                    return bad(f, format!("{v} must be positive"));
                }
            }
            if !(m.ittc_clip.is_finite() && m.ittc_clip > 0.0) {
                return bad("monotonicity.ittc_clip", format!("{} must be positive", m.ittc_clip));
            }
        }
        Ok(())
    }
}

/// Settings of the learner role.
#[derive(Debug, Clone)]
pub struct LearnerRoleConfig {
    /// D4PG settings.
    pub learner: LearnerConfig,
    /// Network shapes.
    pub network: genepi_policy::NetworkConfig,
    /// Sharing mode (tables are `shared` or `agent-<k>`).
    pub sharing: Sharing,
    /// Learning agents.
    pub agents: usize,
    /// Seed of the networks.
    pub seed: u64,
    /// Publish parameters every this many steps.
    pub publish_every_steps: u64,
    /// Sampled batches kept ready per table.
    pub prefetch: usize,
    /// Prioritized replay: send priorities back.
    pub prioritized: bool,
    /// Where `learner.safetensors` is written.
    pub checkpoint_dir: Option<std::path::PathBuf>,
    /// Seconds between checkpoints (and one at shutdown).
    pub checkpoint_every_s: f64,
    /// Continue from the checkpoint in `checkpoint_dir`.
    pub resume: bool,
    /// Stop at the first passing evaluation round.
    pub stop_on_convergence: bool,
    /// Stop when the policy discriminates.
    pub stop_on_discrimination: bool,
    /// Stop when the policy qualifies (converged, discriminates, passes the driving test); takes
    /// precedence over the two above.
    pub stop_on_qualification: bool,
    /// Wall-clock limit.
    pub max_duration: Option<std::time::Duration>,
    /// The run folder (metrics.csv, summary.json, policy.safetensors; config.toml from `config_toml`).
    pub run_dir: Option<std::path::PathBuf>,
    /// The run's resolved configuration, written as `config.toml`.
    pub config_toml: Option<String>,
    /// What the policy is trained on (saved with its weights).
    pub training: genepi_policy::TrainingInfo,
    /// Token and TLS of its server.
    pub server: genepi_proto::access::ServerOptions,
    /// What convergence means (the evaluator's bar and seeds): the learner judges rounds itself.
    pub criteria: crate::reports::Criteria,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn perturbed_copies_move_closer_and_slower_within_the_clips() {
        let m = MonotonicityConfig::default();
        // Row 0: no leader (ithw 0) is skipped; row 1: ithw 1.0, ittc 0.4; row 2: clipped ithw, opening.
        let mut obs = vec![0.0f32; 3 * 11];
        obs[11 + 5] = 1.0;
        obs[11 + 6] = 0.4;
        obs[22 + 5] = 5.0;
        obs[22 + 6] = -4.9;
        let (moved, rows) = m.perturb(&obs, 11);
        assert_eq!(rows, vec![1, 1, 2, 2]);
        let row = |k: usize| &moved[k * 11..(k + 1) * 11];
        assert_eq!((row(0)[5], row(0)[6]), (1.25, 0.5), "closer: both inverse features × 1.25");
        assert_eq!((row(1)[5], row(1)[6]), (1.0, 0.5), "slower leader: ittc + 0.1");
        assert_eq!((row(2)[5], row(2)[6]), (5.0, -5.0), "clipped as the observation clips");
        assert!((row(3)[6] - -4.8).abs() < 1e-6);
        let bad =
            LearnerConfig { monotonicity: Some(MonotonicityConfig { gap_factor: 0.9, ..m }), ..Default::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("monotonicity.gap_factor"));
    }

    #[test]
    fn threads_follow_the_setting_else_the_machine() {
        let set = LearnerConfig { threads: Some(3), ..Default::default() };
        assert_eq!(set.threads(), 3);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(LearnerConfig::default().threads(), cores.min(2));
        let zero = LearnerConfig { threads: Some(0), ..Default::default() };
        assert!(zero.validate().unwrap_err().to_string().contains("threads"));
        let read: LearnerConfig = serde_json::from_str(r#"{"threads": 2, "fused": false}"#).unwrap();
        assert_eq!((read.threads, read.fused), (Some(2), false));
    }
}
