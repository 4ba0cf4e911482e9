//! The D4PG step of [`crate::Learner`] without autograd: the same losses and gradients as the
//! reference step on candle's autograd (`LearnerConfig::fused = false`), computed by
//! hand-written backward passes of the fixed D2RL topology ([`crate::dense`]) into buffers that live
//! as long as the learner, and split into two independent halves that can run on two threads:
//!
//! - the **critic half** reads the target networks and the online critic: target actions and
//!   distribution, the C51 projection, the cross-entropy and the critic's weight gradients;
//! - the **actor half** reads the online actor and the online critic: `Q(o, π(o))`, the gradient
//!   through the critic into the action only (no critic weight gradients), the pre-tanh penalty, the
//!   optional monotonicity prior, and the actor's weight gradients.
//!
//! Both halves read the parameters from before the step; the Adam updates run after both finished.
//! `rayon::join` puts the halves on two threads when the current pool has two (`learner.threads`),
//! and runs them one after the other when it has one.

use crate::adam::Adam;
use crate::config::{LearnerConfig, MonotonicityConfig, PriorStates};
use crate::dense::{self, Grads, Shape, Tape, fit};
use crate::error::{Error, Result};
use crate::projection::project_rows;
use candle_core::{CpuStorage, Storage, StorageRef, Tensor};
use genepi_policy::ops::{cross_entropy_grad_in_place, cross_entropy_row, expectation_grad_in_place, softmax_row};
use genepi_policy::{NetworkConfig, Policy, Support};

/// One network's shape and parameter tensors in layer order, sharing storage with the policy's
/// parameters (Adam, target copies and checkpoint restores write those in place, so these always hold
/// the current values).
#[derive(Debug, Clone)]
struct Net {
    shape: Shape,
    tensors: Vec<Tensor>,
}

/// Read locks on a network's parameters for the length of one half-step.
struct Locked<'a>(Vec<(StorageRef<'a>, usize, usize)>);

impl Net {
    fn new(shape: Shape, tensors: Vec<Tensor>) -> Result<Self> {
        let lens = shape.param_lens();
        if lens.len() != tensors.len() || lens.iter().zip(&tensors).any(|(&n, t)| n != t.elem_count()) {
            return Err(Error::internal(
                "fused step",
                format!("network parameters do not have the shapes of {shape:?}"),
            ));
        }
        Ok(Self { shape, tensors })
    }

    fn lock(&self) -> Result<Locked<'_>> {
        let mut out = Vec::with_capacity(self.tensors.len());
        for t in &self.tensors {
            let (storage, layout) = t.storage_and_layout();
            if !layout.is_contiguous() {
                return Err(Error::internal("fused step", "needs contiguous parameters"));
            }
            out.push((storage, layout.start_offset(), t.elem_count()));
        }
        Ok(Locked(out))
    }
}

impl Locked<'_> {
    fn slices(&self) -> Result<Vec<&[f32]>> {
        self.0
            .iter()
            .map(|(s, start, n)| match &**s {
                Storage::Cpu(CpuStorage::F32(v)) => Ok(&v[*start..*start + *n]),
                _ => Err(Error::internal("fused step", "runs on f32 CPU parameters only")),
            })
            .collect()
    }
}

/// Position of each of `opt`'s parameters in `net`'s layer order.
fn optimiser_order(opt: &Adam, net: &Net) -> Result<Vec<usize>> {
    opt.vars()
        .iter()
        .map(|v| {
            net.tensors
                .iter()
                .position(|t| t.id() == v.as_tensor().id())
                .ok_or_else(|| Error::internal("fused step", "an optimised parameter is not in the network"))
        })
        .collect()
}

/// The transitions of one step as slices.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Batch<'a> {
    pub o: &'a [f32],
    pub u: &'a [f32],
    pub r: &'a [f32],
    pub d: &'a [f32],
    pub o2: &'a [f32],
    pub weights: Option<&'a [f32]>,
    pub rows: usize,
}

impl<'a> Batch<'a> {
    /// The columns of `t`, with optional importance weights (one per row).
    pub(crate) fn of(t: &'a genepi_proto::Transitions, weights: Option<&'a [f32]>) -> Self {
        Self {
            o: &t.observation,
            u: &t.action,
            r: &t.reward,
            d: &t.discount,
            o2: &t.next_observation,
            weights,
            rows: t.len(),
        }
    }
}

/// `[o, tanh(pre)]` row by row into `x`.
fn with_actions(x: &mut Vec<f32>, o: &[f32], pre: &[f32], rows: usize, od: usize, ad: usize) {
    let x = fit(x, rows * (od + ad));
    for ((xr, or), pr) in x.chunks_exact_mut(od + ad).zip(o.chunks_exact(od)).zip(pre.chunks_exact(ad)) {
        xr[..od].copy_from_slice(or);
        for (a, &p) in xr[od..].iter_mut().zip(pr) {
            *a = p.tanh();
        }
    }
}

/// Buffers of the critic half.
#[derive(Debug, Default)]
struct CriticWork {
    target_actor: Tape,
    target_critic: Tape,
    critic: Tape,
    x2: Vec<f32>,
    x: Vec<f32>,
    target: Vec<f32>,
    probs: Vec<f32>,
    g: Vec<f32>,
    grads: Vec<Vec<f32>>,
    sample_loss: Vec<f32>,
}

/// Buffers of the actor half.
#[derive(Debug, Default)]
struct ActorWork {
    actor: Tape,
    critic: Tape,
    moved: Tape,
    extra: Tape,
    x: Vec<f32>,
    g: Vec<f32>,
    g_action: Vec<f32>,
    g_pre: Vec<f32>,
    grads: Vec<Vec<f32>>,
}

/// What the two halves report.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Losses {
    pub critic: f32,
    pub actor: f32,
    pub q_mean: f32,
}

/// The fused step's view of one policy and its buffers.
#[derive(Debug)]
pub(crate) struct FusedPolicy {
    actor: Net,
    critic: Net,
    target_actor: Net,
    target_critic: Net,
    actor_order: Vec<usize>,
    critic_order: Vec<usize>,
    critic_work: CriticWork,
    actor_work: ActorWork,
}

impl FusedPolicy {
    /// Over `online` and `target` (their parameters are read in place at every step) with the
    /// optimisers of the online networks.
    pub(crate) fn new(
        net: &NetworkConfig,
        online: &Policy,
        target: &Policy,
        actor_opt: &Adam,
        critic_opt: &Adam,
    ) -> Result<Self> {
        let a = Shape {
            input: net.observation_dim,
            hidden: net.hidden,
            layers: net.layers,
            output: net.action_dim,
            mixed: net.monotone(),
        };
        let c = Shape { input: net.observation_dim + net.action_dim, output: net.atoms, mixed: false, ..a };
        let actor = Net::new(a, online.actor.dense().tensors())?;
        let critic = Net::new(c, online.critic.dense().tensors())?;
        let grads = |s: &Shape| s.param_lens().into_iter().map(|n| vec![0.0; n]).collect();
        Ok(Self {
            actor_order: optimiser_order(actor_opt, &actor)?,
            critic_order: optimiser_order(critic_opt, &critic)?,
            target_actor: Net::new(a, target.actor.dense().tensors())?,
            target_critic: Net::new(c, target.critic.dense().tensors())?,
            critic_work: CriticWork { grads: grads(&c), ..Default::default() },
            actor_work: ActorWork { grads: grads(&a), ..Default::default() },
            actor,
            critic,
        })
    }

    /// Both halves' gradients from `batch` (on two threads when the current rayon pool has two),
    /// then both Adam updates. Returns the losses, the gradient norms before clipping (actor,
    /// critic) and leaves the per-transition critic loss in [`FusedPolicy::sample_loss`].
    pub(crate) fn step(
        &mut self,
        cfg: &LearnerConfig,
        support: &Support,
        batch: &Batch<'_>,
        rng: &mut rand_chacha::ChaCha8Rng,
        actor_opt: &mut Adam,
        critic_opt: &mut Adam,
    ) -> Result<(Losses, f64, f64)> {
        let losses = self.halves(cfg, support, batch, rng)?;
        let (actor_grads, critic_grads) = (&self.actor_work.grads, &self.critic_work.grads);
        let (actor_order, critic_order) = (&self.actor_order, &self.critic_order);
        let (an, cn) = rayon::join(
            || {
                let g: Vec<&[f32]> = actor_order.iter().map(|&j| actor_grads[j].as_slice()).collect();
                actor_opt.step_slices(&g, cfg.max_grad_norm)
            },
            || {
                let g: Vec<&[f32]> = critic_order.iter().map(|&j| critic_grads[j].as_slice()).collect();
                critic_opt.step_slices(&g, cfg.max_grad_norm)
            },
        );
        Ok((losses, an?, cn?))
    }

    /// Both halves' gradients into the work buffers, side by side when the pool has two threads;
    /// nothing is updated (the comparison with autograd calls it alone).
    pub(crate) fn halves(
        &mut self,
        cfg: &LearnerConfig,
        support: &Support,
        batch: &Batch<'_>,
        rng: &mut rand_chacha::ChaCha8Rng,
    ) -> Result<Losses> {
        let Self { actor, critic, target_actor, target_critic, critic_work, actor_work, .. } = self;
        let (critic_loss, actor_losses) = rayon::join(
            || critic_half(target_actor, target_critic, critic, support, batch, critic_work),
            || actor_half(actor, critic, support, cfg, batch, rng, actor_work),
        );
        let (critic, (actor, q_mean)) = (critic_loss?, actor_losses?);
        Ok(Losses { critic, actor, q_mean })
    }

    /// The last step's per-transition critic loss.
    pub(crate) fn sample_loss(&self) -> &[f32] {
        &self.critic_work.sample_loss
    }

    /// The last step's gradients (actor, critic), each in its optimiser's parameter order.
    #[cfg(test)]
    pub(crate) fn gradients(&self) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
        let pick = |order: &[usize], g: &[Vec<f32>]| order.iter().map(|&j| g[j].clone()).collect();
        (pick(&self.actor_order, &self.actor_work.grads), pick(&self.critic_order, &self.critic_work.grads))
    }
}

/// The critic half: target `m = Φ(R + d·Z'(o', π'(o')))`, the loss `Σ_b c_b·CE(m_b, Z(o_b, u_b))` with
/// `c_b = w_b / B` (or `1 / B`), and the critic's weight gradients. Returns the loss.
fn critic_half(
    target_actor: &Net,
    target_critic: &Net,
    critic: &Net,
    support: &Support,
    batch: &Batch<'_>,
    ws: &mut CriticWork,
) -> Result<f32> {
    let (ta, tc, c) = (target_actor.lock()?, target_critic.lock()?, critic.lock()?);
    let (ta, tc, c) = (ta.slices()?, tc.slices()?, c.slices()?);
    let (a_shape, c_shape) = (&target_actor.shape, &critic.shape);
    let (b, od, ad, n) = (batch.rows, a_shape.input, a_shape.output, c_shape.output);

    dense::forward(a_shape, &ta, batch.o2, b, &mut ws.target_actor);
    with_actions(&mut ws.x2, batch.o2, &ws.target_actor.out, b, od, ad);
    dense::forward(c_shape, &tc, &ws.x2[..b * (od + ad)], b, &mut ws.target_critic);
    let probs = fit(&mut ws.probs, b * n);
    for (p, l) in probs.chunks_exact_mut(n).zip(ws.target_critic.out.chunks_exact(n)) {
        softmax_row(l, p);
    }
    let target = fit(&mut ws.target, b * n);
    project_rows(support, batch.r, batch.d, probs, target);

    let x = fit(&mut ws.x, b * (od + ad));
    for ((xr, o), u) in x.chunks_exact_mut(od + ad).zip(batch.o.chunks_exact(od)).zip(batch.u.chunks_exact(ad)) {
        xr[..od].copy_from_slice(o);
        xr[od..].copy_from_slice(u);
    }
    dense::forward(c_shape, &c, x, b, &mut ws.critic);
    let (g, sample_loss) = (fit(&mut ws.g, b * n), fit(&mut ws.sample_loss, b));
    let mut loss = 0.0;
    for (row, ((l, m), g)) in
        ws.critic.out.chunks_exact(n).zip(target.chunks_exact(n)).zip(g.chunks_exact_mut(n)).enumerate()
    {
        let coef = batch.weights.map_or(1.0, |w| w[row]) / b as f32;
        let lse = softmax_row(l, g);
        sample_loss[row] = cross_entropy_row(l, m, lse);
        loss += coef * sample_loss[row];
        cross_entropy_grad_in_place(g, m, coef);
    }
    dense::backward(c_shape, &c, &mut ws.critic, g, Some(Grads { bufs: &mut ws.grads, accumulate: false }), None);
    Ok(loss)
}

/// The actor half: `−mean Q(o, π(o)) + λ·mean(pre²)` (plus the monotonicity prior when configured)
/// and the actor's weight gradients through a critic whose weights it does not differentiate.
/// Returns the actor loss and `mean Q`.
fn actor_half(
    actor: &Net,
    critic: &Net,
    support: &Support,
    cfg: &LearnerConfig,
    batch: &Batch<'_>,
    rng: &mut rand_chacha::ChaCha8Rng,
    ws: &mut ActorWork,
) -> Result<(f32, f32)> {
    let (aw, cw) = (actor.lock()?, critic.lock()?);
    let (aw, cw) = (aw.slices()?, cw.slices()?);
    let (a_shape, c_shape) = (&actor.shape, &critic.shape);
    let (b, od, ad, n) = (batch.rows, a_shape.input, a_shape.output, c_shape.output);

    dense::forward(a_shape, &aw, batch.o, b, &mut ws.actor);
    with_actions(&mut ws.x, batch.o, &ws.actor.out, b, od, ad);
    dense::forward(c_shape, &cw, &ws.x[..b * (od + ad)], b, &mut ws.critic);
    let g = fit(&mut ws.g, b * n);
    let mut q_sum = 0.0;
    for (l, g) in ws.critic.out.chunks_exact(n).zip(g.chunks_exact_mut(n)) {
        softmax_row(l, g);
        let q: f32 = g.iter().zip(&support.values).map(|(p, z)| p * z).sum();
        q_sum += q;
        expectation_grad_in_place(g, &support.values, q, -1.0 / b as f32);
    }
    let q_mean = q_sum / b as f32;
    let g_action = fit(&mut ws.g_action, b * ad);
    dense::backward(c_shape, &cw, &mut ws.critic, g, None, Some((&mut *g_action, od..od + ad)));

    // Through tanh, plus the penalty λ·mean(pre²) over the batch's B·ad pre-activations.
    let pre = &ws.actor.out[..b * ad];
    let lambda = cfg.pre_tanh_penalty as f32;
    let per = 2.0 * lambda / (b * ad) as f32;
    let g_pre = fit(&mut ws.g_pre, b * ad);
    let mut squares = 0.0;
    for ((gp, &ga), &p) in g_pre.iter_mut().zip(g_action.iter()).zip(pre) {
        let a = p.tanh();
        *gp = ga * (1.0 - a * a) + per * p;
        squares += p * p;
    }
    let mut loss = lambda * squares / (b * ad) as f32 - q_mean;
    dense::backward(a_shape, &aw, &mut ws.actor, g_pre, Some(Grads { bufs: &mut ws.grads, accumulate: false }), None);

    if let Some(m) = &cfg.monotonicity
        && m.weight > 0.0
    {
        loss += monotonicity(m, a_shape, &aw, batch, rng, ws)?;
    }
    Ok((loss, q_mean))
}

/// The monotonicity prior (see `MonotonicityConfig`): `weight/(2(B + E))·Σ relu(π(o′) − π(o))` over
/// the perturbed copies `o′` of the batch's states and `E` random states, `π(o)` held fixed; its
/// gradient is added to the actor's. Returns its value.
fn monotonicity(
    m: &MonotonicityConfig,
    shape: &Shape,
    aw: &[&[f32]],
    batch: &Batch<'_>,
    rng: &mut rand_chacha::ChaCha8Rng,
    ws: &mut ActorWork,
) -> Result<f32> {
    let (b, od, ad) = (batch.rows, shape.input, shape.output);
    let PriorStates { here, extra, moved, rows } = m.states(batch.o, od, rng)?;
    if rows.is_empty() {
        return Ok(0.0);
    }
    // π(o) of row r of `here`: the batch's from the actor half's forward pass, the random states' here.
    let pre_here = |r: usize, j: usize, ws: &ActorWork| -> f32 {
        if r < b { ws.actor.out[r * ad + j] } else { ws.extra.out[(r - b) * ad + j] }
    };
    if extra > 0 {
        dense::forward(shape, aw, &here[b * od..], extra, &mut ws.extra);
    }
    dense::forward(shape, aw, &moved, rows.len(), &mut ws.moved);
    let coef = (m.weight / (2 * (b + extra)) as f64) as f32;
    let mut g = vec![0.0; rows.len() * ad];
    let mut excess = 0.0;
    for (i, &src) in rows.iter().enumerate() {
        for j in 0..ad {
            let a_moved = ws.moved.out[i * ad + j].tanh();
            let diff = a_moved - pre_here(src as usize, j, ws).tanh();
            // candle's ReLU passes the gradient at 0 too (its mask is `x ≥ 0`); so does this.
            if diff >= 0.0 {
                excess += diff;
                g[i * ad + j] = coef * (1.0 - a_moved * a_moved);
            }
        }
    }
    dense::backward(shape, aw, &mut ws.moved, &g, Some(Grads { bufs: &mut ws.grads, accumulate: true }), None);
    Ok(excess * coef)
}
