//! The D2RL ("deep dense") actor and distributional critic, on candle tensors.
//!
//! `h1 = relu(W1·x)`, `h_k = relu(W_k·[h_{k−1}, x])` for k ≥ 2, output `W_o·h_L` (Sinha et al. 2020).
//! The actor squashes its output with tanh; the critic's output are logits over the atoms of a
//! [`Support`]. A monotone actor ([`NetworkConfig::monotone_inputs`]) has the same topology with the
//! mixed activations of [`Activation::Mixed`] and sign-constrained weights ([`crate::monotone`]).

use crate::config::NetworkConfig;
use crate::error::Result;
use crate::monotone::{RowSigns, actor_constraints};
use crate::ops::{Activation, bias_act};
use crate::params::Params;
use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

/// `y = x·W + b`.
#[derive(Debug, Clone)]
pub struct Linear {
    /// `[in, out]`: stored transposed relative to PyTorch, so that neither the forward pass nor the
    /// backward pass needs a transpose node (and its gradient accumulation).
    pub weight: Tensor,
    /// `[out]`.
    pub bias: Tensor,
}

impl Linear {
    /// x: `[batch, in]` → `[batch, out]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, Activation::Linear)
    }

    /// x: `[batch, in]` → `act(x·W + b)`, `[batch, out]`, the bias and activation fused into one op.
    pub fn forward_act(&self, x: &Tensor, act: Activation) -> Result<Tensor> {
        bias_act(&x.matmul(&self.weight)?, &self.bias, act)
    }

    fn detached(&self) -> Self {
        Self { weight: self.weight.detach(), bias: self.bias.detach() }
    }
}

/// A D2RL network: dense connections from the input to every hidden layer.
#[derive(Debug, Clone)]
pub struct DenseNet {
    hidden: Vec<Linear>,
    out: Linear,
    /// The hidden layers' activation: ReLU, or the monotone actor's mix.
    activation: Activation,
}

fn layer_name(k: usize) -> String {
    format!("l{}", k + 1)
}

fn activation_of(constraints: &[(String, RowSigns)]) -> Activation {
    if constraints.is_empty() { Activation::Relu } else { Activation::Mixed }
}

impl DenseNet {
    /// Creates its parameters under `prefix` in `params` (PyTorch's default uniform
    /// ±1/√fan_in; the output layer ±`out_bound` when given) and returns the network on them. With
    /// `constraints` (a monotone actor's, [`crate::monotone::actor_constraints`]) each constrained weight
    /// takes its row's sign (`s·|w|` of the same draw) and the hidden layers the mixed activations.
    pub fn init(
        params: &mut Params,
        prefix: &str,
        (input, hidden, layers, output): (usize, usize, usize, usize),
        out_bound: Option<f32>,
        constraints: &[(String, RowSigns)],
        rng: &mut ChaCha8Rng,
    ) -> Result<Self> {
        let mut linear = |name: String, fan_in: usize, fan_out: usize, bound: Option<f32>| -> Result<Linear> {
            let b = bound.unwrap_or(1.0 / (fan_in as f32).sqrt());
            let wname = format!("{name}.weight");
            let weight = params.add_uniform(&format!("{prefix}.{wname}"), &[fan_in, fan_out], b, rng)?;
            let weight = match constraints.iter().find(|(n, _)| *n == wname) {
                Some((_, signs)) => {
                    let mut w: Vec<f32> = weight.as_tensor().flatten_all()?.to_vec1()?;
                    signs.orient(&mut w);
                    weight.set(&Tensor::from_vec(w, (fan_in, fan_out), weight.device())?)?;
                    weight
                }
                None => weight,
            };
            let bias = params.add_uniform(&format!("{prefix}.{name}.bias"), &[fan_out], b, rng)?;
            Ok(Linear { weight: weight.as_tensor().clone(), bias: bias.as_tensor().clone() })
        };
        let mut hs = Vec::with_capacity(layers);
        for k in 0..layers {
            let fan_in = if k == 0 { input } else { hidden + input };
            hs.push(linear(layer_name(k), fan_in, hidden, None)?);
        }
        let out = linear("out".to_owned(), hidden, output, out_bound)?;
        Ok(Self { hidden: hs, out, activation: activation_of(constraints) })
    }

    /// The network over existing parameters under `prefix`; `monotone` picks the mixed activations.
    pub fn from_params(params: &Params, prefix: &str, layers: usize, monotone: bool) -> Result<Self> {
        let linear = |name: String| -> Result<Linear> {
            Ok(Linear {
                weight: params.get(&format!("{prefix}.{name}.weight"))?.as_tensor().clone(),
                bias: params.get(&format!("{prefix}.{name}.bias"))?.as_tensor().clone(),
            })
        };
        let hidden = (0..layers).map(|k| linear(layer_name(k))).collect::<Result<_>>()?;
        let activation = if monotone { Activation::Mixed } else { Activation::Relu };
        Ok(Self { hidden, out: linear("out".to_owned())?, activation })
    }

    /// The hidden layers' activation.
    pub fn activation(&self) -> Activation {
        self.activation
    }

    /// Its parameter tensors in layer order `W1, b1, …, W_L, b_L, W_o, b_o`, sharing storage with the
    /// parameters (for passes that read the weights directly, such as the learner's fused step).
    pub fn tensors(&self) -> Vec<Tensor> {
        self.hidden.iter().chain([&self.out]).flat_map(|l| [l.weight.clone(), l.bias.clone()]).collect()
    }

    /// Its hidden layers, first to last (layer k ≥ 2 takes `[h_{k−1}, x]`).
    pub fn hidden(&self) -> &[Linear] {
        &self.hidden
    }

    /// Its output layer.
    pub fn output(&self) -> &Linear {
        &self.out
    }

    /// The same network with gradients stopped at its weights (gradients still flow to its input).
    pub fn detached(&self) -> Self {
        Self {
            hidden: self.hidden.iter().map(Linear::detached).collect(),
            out: self.out.detached(),
            activation: self.activation,
        }
    }

    /// x: `[batch, in]` → `[batch, out]` (no output activation).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let act = self.activation;
        let mut h = self.hidden[0].forward_act(x, act)?;
        for layer in &self.hidden[1..] {
            h = layer.forward_act(&Tensor::cat(&[&h, x], 1)?, act)?;
        }
        self.out.forward(&h)
    }
}

/// π(o) → u ∈ [−1, 1].
#[derive(Debug, Clone)]
pub struct ActorNet {
    net: DenseNet,
}

impl ActorNet {
    /// Creates the actor's parameters under `prefix` (e.g. `actor`).
    pub fn init(params: &mut Params, prefix: &str, cfg: &NetworkConfig, rng: &mut ChaCha8Rng) -> Result<Self> {
        let shape = (cfg.observation_dim, cfg.hidden, cfg.layers, cfg.action_dim);
        let constraints = actor_constraints(cfg);
        Ok(Self { net: DenseNet::init(params, prefix, shape, Some(cfg.actor_output_init), &constraints, rng)? })
    }

    /// The actor over existing parameters.
    pub fn from_params(params: &Params, prefix: &str, cfg: &NetworkConfig) -> Result<Self> {
        Ok(Self { net: DenseNet::from_params(params, prefix, cfg.layers, cfg.monotone())? })
    }

    /// The underlying D2RL network.
    pub fn dense(&self) -> &DenseNet {
        &self.net
    }

    /// obs: `[batch, obs_dim]` → (action `[batch, act_dim]` = tanh(pre), pre-activation `[batch, act_dim]`).
    pub fn forward(&self, obs: &Tensor) -> Result<(Tensor, Tensor)> {
        let pre = self.net.forward(obs)?;
        Ok((pre.tanh()?, pre))
    }

    /// Noise-free actions for `n` observations laid out row-major in `obs`.
    pub fn act(&self, obs: &[f32], n: usize, device: &Device) -> Result<Vec<f32>> {
        if n == 0 {
            return Ok(Vec::new());
        }
        let x = Tensor::from_slice(obs, (n, obs.len() / n), device)?;
        Ok(self.forward(&x)?.0.flatten_all()?.to_vec1()?)
    }
}

/// Z(o, u) → logits over the support's atoms.
#[derive(Debug, Clone)]
pub struct CriticNet {
    net: DenseNet,
}

impl CriticNet {
    /// Creates the critic's parameters under `prefix` (e.g. `critic`).
    pub fn init(params: &mut Params, prefix: &str, cfg: &NetworkConfig, rng: &mut ChaCha8Rng) -> Result<Self> {
        let shape = (cfg.observation_dim + cfg.action_dim, cfg.hidden, cfg.layers, cfg.atoms);
        Ok(Self { net: DenseNet::init(params, prefix, shape, None, &[], rng)? })
    }

    /// The critic over existing parameters.
    pub fn from_params(params: &Params, prefix: &str, cfg: &NetworkConfig) -> Result<Self> {
        Ok(Self { net: DenseNet::from_params(params, prefix, cfg.layers, false)? })
    }

    /// The same critic with gradients stopped at its weights.
    pub fn detached(&self) -> Self {
        Self { net: self.net.detached() }
    }

    /// The underlying D2RL network.
    pub fn dense(&self) -> &DenseNet {
        &self.net
    }

    /// obs: `[batch, obs_dim]`, action: `[batch, act_dim]` → logits `[batch, atoms]`.
    pub fn logits(&self, obs: &Tensor, action: &Tensor) -> Result<Tensor> {
        self.net.forward(&Tensor::cat(&[obs, action], 1)?)
    }
}

/// The fixed categorical support z_1..z_n, evenly spaced on [v_min, v_max].
#[derive(Debug, Clone)]
pub struct Support {
    /// `[atoms]`.
    pub atoms: Tensor,
    /// The atoms' values.
    pub values: Vec<f32>,
    /// Smallest atom.
    pub v_min: f32,
    /// Largest atom.
    pub v_max: f32,
    /// Number of atoms.
    pub n: usize,
}

impl Support {
    /// The support of `cfg`.
    pub fn new(cfg: &NetworkConfig, device: &Device) -> Result<Self> {
        let n = cfg.atoms;
        let step = (cfg.v_max - cfg.v_min) / (n - 1) as f32;
        let values: Vec<f32> = (0..n).map(|i| cfg.v_min + step * i as f32).collect();
        Ok(Self { atoms: Tensor::from_slice(&values, n, device)?, values, v_min: cfg.v_min, v_max: cfg.v_max, n })
    }

    /// Distance between two atoms.
    pub fn delta(&self) -> f32 {
        (self.v_max - self.v_min) / (self.n - 1) as f32
    }

    /// logits: `[batch, atoms]` → Q = Σ softmax(logits)·z, `[batch]` (differentiable in the logits).
    pub fn expectation(&self, logits: &Tensor) -> Result<Tensor> {
        crate::ops::expectation(logits, &self.values)
    }
}
