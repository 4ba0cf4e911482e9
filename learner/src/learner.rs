//! [`Learner::step`]: one D4PG update of one policy from one batch (docs/ALGORITHM.md), as a handful of batched
//! tensor operations per network.

use crate::adam::Adam;
use crate::config::{LearnerConfig, PriorStates};
use crate::error::{Error, Result};
use crate::fused::{Batch, FusedPolicy, Losses};
use crate::projection::project;
use candle_core::{Device, Tensor, Var};
use candle_nn::ops::softmax_last_dim;
use genepi_policy::monotone::{RowSigns, actor_constraints};
use genepi_policy::{NetworkConfig, Policy, PolicySet, Sharing, Support, policy_seed};
use genepi_proto::Transitions;

/// What one step measured.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepMetrics {
    /// The policy updated.
    pub policy: usize,
    /// Cross-entropy between the projected target and the critic, batch mean.
    pub critic_loss: f32,
    /// `−mean(Q(o, π(o))) + λ·mean(p²)`.
    pub actor_loss: f32,
    /// `mean(Q(o, π(o)))`.
    pub q_mean: f32,
    /// Gradient norms before clipping.
    pub critic_grad_norm: f32,
    /// Gradient norms before clipping.
    pub actor_grad_norm: f32,
    /// Per-transition critic loss (a priority for prioritized replay).
    pub sample_loss: Vec<f32>,
}

/// One policy's online and target networks and optimisers.
#[derive(Debug)]
pub struct PolicyState {
    /// Online networks.
    pub online: Policy,
    /// Target networks (hard copies every `target_update_period` steps, or soft updates).
    pub target: Policy,
    /// Adam of the actor's parameters.
    pub actor_opt: Adam,
    /// Adam of the critic's parameters.
    pub critic_opt: Adam,
    /// Updates applied to this policy.
    pub steps: u64,
    /// The fused step's view of these networks and its buffers (`LearnerConfig::fused`).
    fused: Option<FusedPolicy>,
}

/// The D4PG learner over a policy set.
#[derive(Debug)]
pub struct Learner {
    cfg: LearnerConfig,
    net: NetworkConfig,
    sharing: Sharing,
    agents: usize,
    support: Support,
    policies: Vec<PolicyState>,
    steps: u64,
    next: usize,
    device: Device,
    /// Draws the monotonicity prior's random states.
    rng: rand_chacha::ChaCha8Rng,
}

fn vars_with_prefix(p: &Policy, prefix: &str) -> Vec<Var> {
    p.params.with_prefix(prefix).map(|(_, v)| v.clone()).collect()
}

/// The row signs of each actor parameter in the order of [`vars_with_prefix`] (a monotone actor's
/// weights; `None` for biases and for an unconstrained actor).
fn actor_signs(p: &Policy, net: &NetworkConfig) -> Vec<Option<RowSigns>> {
    let constraints = actor_constraints(net);
    p.params
        .with_prefix("actor.")
        .map(|(name, _)| {
            let name = name.strip_prefix("actor.").unwrap_or(name);
            constraints.iter().find(|(n, _)| n == name).map(|(_, s)| s.clone())
        })
        .collect()
}

impl Learner {
    /// Fresh networks for `agents` agents (`sharing` decides how many policies), deterministic from
    /// `seed`; policy k is initialised exactly as [`PolicySet::init`] initialises actor k.
    pub fn new(cfg: LearnerConfig, net: NetworkConfig, sharing: Sharing, agents: usize, seed: u64) -> Result<Self> {
        cfg.validate()?;
        net.validate()?;
        if agents == 0 {
            return Err(Error::Config { field: "agents".into(), problem: "must be at least 1".into() });
        }
        let device = Device::Cpu;
        let lr = cfg.learning_rate_for(sharing);
        let policies = (0..sharing.policies(agents))
            .map(|k| {
                let online = Policy::init(&net, policy_seed(seed, k), &device)?;
                let target = online.deep_clone(&net)?;
                let adam = |vars| Adam::new(vars, lr, cfg.adam_beta1, cfg.adam_beta2, cfg.adam_epsilon);
                let actor_opt =
                    adam(vars_with_prefix(&online, "actor.")).with_constraints(actor_signs(&online, &net))?;
                let critic_opt = adam(vars_with_prefix(&online, "critic."));
                let fused = match cfg.fused {
                    true => Some(FusedPolicy::new(&net, &online, &target, &actor_opt, &critic_opt)?),
                    false => None,
                };
                Ok(PolicyState { actor_opt, critic_opt, online, target, steps: 0, fused })
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            support: Support::new(&net, &device)?,
            cfg,
            net,
            sharing,
            agents,
            policies,
            steps: 0,
            next: 0,
            device,
            rng: rand::SeedableRng::seed_from_u64(seed ^ 0x3070_7070_0000_0001),
        })
    }

    /// The config.
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    /// Network shapes.
    pub fn network(&self) -> &NetworkConfig {
        &self.net
    }

    /// Sharing mode.
    pub fn sharing(&self) -> Sharing {
        self.sharing
    }

    /// Steps applied over every policy.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Policies learned.
    pub fn policies(&self) -> &[PolicyState] {
        &self.policies
    }

    /// The policy the next round-robin step should update (always 0 when shared).
    pub fn next_policy(&self) -> usize {
        self.next
    }

    /// Makes `policy` the next one to update (round-robin continues from there).
    pub fn skip_to(&mut self, policy: usize) {
        self.next = policy % self.policies.len();
    }

    /// The actors as they are now, for acting.
    pub fn policy_set(&self) -> Result<PolicySet> {
        let online: Vec<Policy> = self.policies.iter().map(|p| p.online.clone()).collect();
        let mut set = PolicySet::from_policies(&self.net, self.sharing, self.agents, &online)?;
        set.learner_step = self.steps;
        Ok(set)
    }

    /// One D4PG update of `policy` from `batch`, with optional importance weights (`[batch]`).
    ///
    /// 1. target: `softmax(Z'(o', π'(o')))` on atoms `R + d·z`, projected onto the support;
    /// 2. critic: cross-entropy between that and `log_softmax(Z(o, u))`;
    /// 3. actor: `−mean(Q(o, π(o))) + λ·mean(p²)`, gradients into the actor only;
    /// 4. Adam on each network, gradients clipped to a global norm; both losses use the parameters
    ///    from before this step;
    /// 5. target copy every `target_update_period` steps of this policy (or a soft update).
    pub fn step(&mut self, policy: usize, batch: &Transitions, weights: Option<&[f32]>) -> Result<StepMetrics> {
        let b = batch.len();
        let (od, ad) = (self.net.observation_dim, self.net.action_dim);
        if b == 0 {
            return Err(Error::Batch("empty batch".into()));
        }
        if batch.observation_dim != od || batch.action_dim != ad {
            return Err(Error::Batch(format!(
                "dimensions {}×{} do not match the networks' {od}×{ad}",
                batch.observation_dim, batch.action_dim
            )));
        }
        if policy >= self.policies.len() {
            return Err(Error::Batch(format!("policy {policy} of {}", self.policies.len())));
        }
        let w = match weights {
            Some(w) if w.len() == b => Some(w),
            Some(w) => {
                return Err(Error::Batch(format!("{} weights for {b} transitions", w.len())));
            }
            None => None,
        };
        let (losses, actor_norm, critic_norm, sample_loss) = if self.policies[policy].fused.is_some() {
            self.step_fused(policy, batch, w)?
        } else {
            self.step_autograd(policy, batch, w)?
        };
        let cfg = &self.cfg;
        let p = &mut self.policies[policy];
        p.steps += 1;
        self.steps += 1;

        // 5. Targets.
        match cfg.target_tau {
            Some(tau) => p.target.params.blend_from(&p.online.params, tau)?,
            None if p.steps.is_multiple_of(cfg.target_update_period) => p.target.params.copy_from(&p.online.params)?,
            None => {}
        }
        self.next = (policy + 1) % self.policies.len();

        Ok(StepMetrics {
            policy,
            critic_loss: losses.critic,
            actor_loss: losses.actor,
            q_mean: losses.q_mean,
            critic_grad_norm: critic_norm as f32,
            actor_grad_norm: actor_norm as f32,
            sample_loss,
        })
    }

    /// Steps 1–4 on the fused path: losses, norms (actor, critic) and per-transition critic loss.
    fn step_fused(
        &mut self,
        policy: usize,
        batch: &Transitions,
        weights: Option<&[f32]>,
    ) -> Result<(Losses, f64, f64, Vec<f32>)> {
        let slices = Batch::of(batch, weights);
        let p = &mut self.policies[policy];
        let fused = p.fused.as_mut().ok_or_else(|| Error::internal("fused step", "is off in this learner"))?;
        let (losses, an, cn) =
            fused.step(&self.cfg, &self.support, &slices, &mut self.rng, &mut p.actor_opt, &mut p.critic_opt)?;
        Ok((losses, an, cn, fused.sample_loss().to_vec()))
    }

    /// The reference losses and gradients of steps 1–3 on candle's autograd, before any update:
    /// (actor loss, critic loss, mean Q, per-transition critic loss).
    fn autograd_losses(
        &mut self,
        policy: usize,
        batch: &Transitions,
        weights: Option<&[f32]>,
    ) -> Result<(Tensor, Tensor, Tensor, Tensor)> {
        let b = batch.len();
        let (od, ad) = (self.net.observation_dim, self.net.action_dim);
        let dev = &self.device;
        let o = Tensor::from_slice(&batch.observation, (b, od), dev)?;
        let u = Tensor::from_slice(&batch.action, (b, ad), dev)?;
        let r = Tensor::from_slice(&batch.reward, (b, 1), dev)?;
        let d = Tensor::from_slice(&batch.discount, (b, 1), dev)?;
        let o2 = Tensor::from_slice(&batch.next_observation, (b, od), dev)?;
        let w = weights.map(|w| Tensor::from_slice(w, b, dev)).transpose()?;
        let weighted_mean = |x: &Tensor| -> Result<Tensor> {
            Ok(match &w {
                Some(w) => (x * w)?.mean_all()?,
                None => x.mean_all()?,
            })
        };
        let (cfg, support) = (&self.cfg, &self.support);
        let p = &mut self.policies[policy];
        let rng = &mut self.rng;

        // 1. Target distribution (no gradient).
        let (u2, _) = p.target.actor.forward(&o2)?;
        let probs2 = softmax_last_dim(&p.target.critic.logits(&o2, &u2)?)?;
        let target = project(support, &r, &d, &probs2)?.detach();

        // 3. ActorNet loss through a weight-detached critic (from the pre-update parameters).
        let (a, pre) = p.online.actor.forward(&o)?;
        let q = support.expectation(&p.online.critic.detached().logits(&o, &a)?)?;
        let q_mean = q.mean_all()?;
        let penalty = (pre.sqr()?.mean_all()? * cfg.pre_tanh_penalty)?;
        let mut actor_loss = (penalty - &q_mean)?;
        if let Some(m) = &cfg.monotonicity
            && m.weight > 0.0
        {
            let PriorStates { here, extra, moved, rows } = m.states(&batch.observation, od, rng)?;
            if !rows.is_empty() {
                let n = rows.len();
                let moved = Tensor::from_slice(&moved, (n, od), dev)?;
                let rows = Tensor::from_vec(rows, n, dev)?;
                let (a_moved, _) = p.online.actor.forward(&moved)?;
                let base = if extra > 0 {
                    let (a_extra, _) =
                        p.online.actor.forward(&Tensor::from_slice(&here[b * od..], (extra, od), dev)?)?;
                    Tensor::cat(&[&a.detach(), &a_extra.detach()], 0)?
                } else {
                    a.detach()
                };
                let a_here = base.index_select(&rows, 0)?;
                // Sum over the perturbed copies, over 2 per state: rows without a leader count as satisfied.
                let excess = (a_moved - a_here)?.relu()?.sum_all()?;
                actor_loss = (actor_loss + (excess * (m.weight / (2 * (b + extra)) as f64))?)?;
            }
        }

        // 2. CriticNet loss.
        let sample_loss = genepi_policy::ops::cross_entropy(&p.online.critic.logits(&o, &u)?, &target)?;
        let critic_loss = weighted_mean(&sample_loss)?;

        Ok((actor_loss, critic_loss, q_mean, sample_loss))
    }

    /// Steps 1–4 on candle's autograd (the reference the fused step is checked against).
    fn step_autograd(
        &mut self,
        policy: usize,
        batch: &Transitions,
        weights: Option<&[f32]>,
    ) -> Result<(Losses, f64, f64, Vec<f32>)> {
        let (actor_loss, critic_loss, q_mean, sample_loss) = self.autograd_losses(policy, batch, weights)?;
        let (actor_grads, critic_grads) = (actor_loss.backward()?, critic_loss.backward()?);
        let max_norm = self.cfg.max_grad_norm;
        let p = &mut self.policies[policy];
        let actor_norm = p.actor_opt.step(&actor_grads, max_norm)?;
        let critic_norm = p.critic_opt.step(&critic_grads, max_norm)?;
        let losses =
            Losses { critic: critic_loss.to_scalar()?, actor: actor_loss.to_scalar()?, q_mean: q_mean.to_scalar()? };
        Ok((losses, actor_norm, critic_norm, sample_loss.to_vec1()?))
    }
}

/// One path's gradients of a step (actor, critic; each in its optimiser's order) and its losses.
#[cfg(test)]
pub(crate) type PathGradients = (Vec<Vec<f32>>, Vec<Vec<f32>>, Losses);

#[cfg(test)]
impl Learner {
    /// Gradients (actor, critic; each in its optimiser's order) and losses of one step of `policy` from
    /// both paths, from the same parameters and the same random draws; nothing is updated.
    pub(crate) fn gradients_both_ways(
        &mut self,
        policy: usize,
        batch: &Transitions,
        weights: Option<&[f32]>,
    ) -> Result<[PathGradients; 2]> {
        let rng = self.rng.clone();
        let (al, cl, q, _) = self.autograd_losses(policy, batch, weights)?;
        let (ag, cg) = (al.backward()?, cl.backward()?);
        let p = &self.policies[policy];
        let flat = |opt: &Adam, g: &candle_core::backprop::GradStore| -> Result<Vec<Vec<f32>>> {
            opt.vars()
                .iter()
                .map(|v| match g.get(v.as_tensor()) {
                    Some(t) => Ok(t.flatten_all()?.to_vec1()?),
                    None => Ok(vec![0.0; v.elem_count()]),
                })
                .collect()
        };
        let reference = (
            flat(&p.actor_opt, &ag)?,
            flat(&p.critic_opt, &cg)?,
            Losses { critic: cl.to_scalar()?, actor: al.to_scalar()?, q_mean: q.to_scalar()? },
        );
        self.rng = rng;
        let slices = Batch::of(batch, weights);
        let p = &mut self.policies[policy];
        let fused = p.fused.as_mut().ok_or_else(|| Error::internal("fused step", "is off in this learner"))?;
        let losses = fused.halves(&self.cfg, &self.support, &slices, &mut self.rng)?;
        let (a, c) = fused.gradients();
        Ok([reference, (a, c, losses)])
    }
}

/// The counters a checkpoint needs besides the tensors.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LearnerCounters {
    /// Steps over every policy.
    pub steps: u64,
    /// The next policy of the round-robin.
    pub next: usize,
    /// Per policy: steps applied, and the Adam step counts of the actor and the critic.
    pub policies: Vec<(u64, u64, u64)>,
}

fn moments_tensor(v: &[f32], like: &Var) -> Result<Tensor> {
    Ok(Tensor::from_slice(v, like.shape(), like.device())?)
}

impl Learner {
    /// Everything needed to continue training: online and target weights and Adam moments as named
    /// tensors (`policy.<k>.online.<param>`, `policy.<k>.target.<param>`,
    /// `policy.<k>.adam.<actor|critic>.<m|v>.<i>`), and the counters.
    pub fn state(&self) -> Result<(std::collections::BTreeMap<String, Tensor>, LearnerCounters)> {
        let mut t = std::collections::BTreeMap::new();
        for (k, p) in self.policies.iter().enumerate() {
            for (name, v) in p.online.params.iter() {
                t.insert(format!("policy.{k}.online.{name}"), v.as_tensor().copy()?);
            }
            for (name, v) in p.target.params.iter() {
                t.insert(format!("policy.{k}.target.{name}"), v.as_tensor().copy()?);
            }
            for (which, opt) in [("actor", &p.actor_opt), ("critic", &p.critic_opt)] {
                for (i, var) in opt.vars().iter().enumerate() {
                    t.insert(format!("policy.{k}.adam.{which}.m.{i:02}"), moments_tensor(&opt.m[i], var)?);
                    t.insert(format!("policy.{k}.adam.{which}.v.{i:02}"), moments_tensor(&opt.v[i], var)?);
                }
            }
        }
        let counters = LearnerCounters {
            steps: self.steps,
            next: self.next,
            policies: self.policies.iter().map(|p| (p.steps, p.actor_opt.t, p.critic_opt.t)).collect(),
        };
        Ok((t, counters))
    }

    /// Restores what [`Learner::state`] saved into a learner built with the same config; every tensor
    /// must be present with its shape (else [`Error::Checkpoint`] naming `path`, the file they came from).
    pub fn restore(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        c: &LearnerCounters,
        path: &std::path::Path,
    ) -> Result<()> {
        let bad = |problem: String| Error::Checkpoint { path: path.to_path_buf(), problem };
        if c.policies.len() != self.policies.len() {
            return Err(bad(format!("has {} policies, this learner {}", c.policies.len(), self.policies.len())));
        }
        let get = |name: &str, shape: &candle_core::Shape| -> Result<Tensor> {
            let t = tensors.get(name).ok_or_else(|| bad(format!("misses {name:?}")))?;
            if t.shape() != shape {
                return Err(bad(format!("{name:?} has shape {:?}, expected {shape:?}", t.dims())));
            }
            Ok(t.clone())
        };
        for (k, p) in self.policies.iter_mut().enumerate() {
            for (name, v) in p.online.params.iter() {
                v.set(&get(&format!("policy.{k}.online.{name}"), v.shape())?)?;
            }
            for (name, v) in p.target.params.iter() {
                v.set(&get(&format!("policy.{k}.target.{name}"), v.shape())?)?;
            }
            for (which, opt) in [("actor", &mut p.actor_opt), ("critic", &mut p.critic_opt)] {
                let shapes: Vec<candle_core::Shape> = opt.vars().iter().map(|v| v.shape().clone()).collect();
                for (i, shape) in shapes.iter().enumerate() {
                    opt.m[i] = get(&format!("policy.{k}.adam.{which}.m.{i:02}"), shape)?.flatten_all()?.to_vec1()?;
                    opt.v[i] = get(&format!("policy.{k}.adam.{which}.v.{i:02}"), shape)?.flatten_all()?.to_vec1()?;
                }
            }
            let (steps, at, ct) = c.policies[k];
            p.steps = steps;
            p.actor_opt.t = at;
            p.critic_opt.t = ct;
        }
        self.steps = c.steps;
        self.next = c.next % self.policies.len();
        Ok(())
    }
}

/// A batch of `n` plausible random transitions of the road's dimensions (observations in the road's
/// ranges, one termination in 17), seeded: what the learner benchmarks and profilers step on.
pub fn random_batch(n: usize, seed: u64) -> Transitions {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let od = genepi_sim::OBS_DIM;
    let mut t = Transitions::with_capacity(od, 1, n);
    for i in 0..n {
        let o: Vec<f32> = (0..od).map(|_| rng.random_range(0.0..1.5)).collect();
        let o2: Vec<f32> = (0..od).map(|_| rng.random_range(0.0..1.5)).collect();
        t.push(genepi_proto::transitions::TransitionRef {
            observation: &o,
            action: &[rng.random_range(-1.0..1.0)],
            reward: rng.random_range(-1.0..1.0),
            discount: if i % 17 == 0 { 0.0 } else { 0.85f32.powi(5) },
            next_observation: &o2,
            agent_id: 0,
            policy_version: 0,
        })
        .expect("rows of the road's dimensions");
    }
    t
}
