//! Policy sets: which network drives which agent, and their weights as versioned safetensors.
//!
//! `shared` (GENEPI): one policy for every agent. `individual` (the paper's decentralized baseline):
//! one policy per agent. Both act through [`PolicySet::act`], one forward pass per policy present.

use crate::config::NetworkConfig;
use crate::error::{Error, Result};
use crate::network::{ActorNet, CriticNet};
use crate::params::{Params, from_safetensors, to_safetensors};
use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

/// How agents map to policies.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sharing {
    /// One policy for every agent (GENEPI).
    Shared,
    /// One policy per agent (the decentralized baseline).
    Individual,
}

impl Sharing {
    /// Policies in a set for `agents` agents.
    pub fn policies(self, agents: usize) -> usize {
        match self {
            Sharing::Shared => 1,
            Sharing::Individual => agents,
        }
    }

    /// The policy of agent `agent`.
    pub fn policy_of(self, agent: usize) -> usize {
        match self {
            Sharing::Shared => 0,
            Sharing::Individual => agent,
        }
    }

    /// The replay table that holds policy `k`'s transitions: `shared`, or `agent-<k>`.
    pub fn table_name(self, k: usize) -> String {
        match self {
            Sharing::Shared => "shared".to_owned(),
            Sharing::Individual => format!("agent-{k}"),
        }
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Sharing::Shared => "shared",
            Sharing::Individual => "individual",
        }
    }
}

impl fmt::Display for Sharing {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Sharing {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self> {
        match s {
            "shared" => Ok(Sharing::Shared),
            "individual" => Ok(Sharing::Individual),
            _ => Err(Error::Input(format!("unknown sharing {s:?} (expected shared or individual)"))),
        }
    }
}

/// Seed of policy `k` of a set seeded with `seed` (SplitMix64 of both).
pub fn policy_seed(seed: u64, k: usize) -> u64 {
    let mut z = seed.wrapping_add(0x9E37_79B9_7F4A_7C15u64.wrapping_mul(k as u64 + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One policy's online networks for learning: an actor (`actor.*`) and a critic (`critic.*`) over one
/// parameter map.
#[derive(Debug, Clone)]
pub struct Policy {
    /// Every parameter, actor and critic.
    pub params: Params,
    /// π.
    pub actor: ActorNet,
    /// Z.
    pub critic: CriticNet,
}

impl Policy {
    /// Fresh networks, deterministic from `seed`.
    pub fn init(cfg: &NetworkConfig, seed: u64, device: &Device) -> Result<Self> {
        cfg.validate()?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut params = Params::new(device);
        let actor = ActorNet::init(&mut params, "actor", cfg, &mut rng)?;
        let critic = CriticNet::init(&mut params, "critic", cfg, &mut rng)?;
        Ok(Self { params, actor, critic })
    }

    /// Networks over existing parameters (for target copies).
    pub fn from_params(params: Params, cfg: &NetworkConfig) -> Result<Self> {
        let actor = ActorNet::from_params(&params, "actor", cfg)?;
        let critic = CriticNet::from_params(&params, "critic", cfg)?;
        Ok(Self { params, actor, critic })
    }

    /// An independent copy (its own storage).
    pub fn deep_clone(&self, cfg: &NetworkConfig) -> Result<Self> {
        Self::from_params(self.params.deep_clone()?, cfg)
    }
}

/// Metadata keys of a policy file.
const FORMAT: &str = "genepi.policy.v1";

/// The actor networks of a run and which agent each drives, at one version.
#[derive(Debug, Clone)]
pub struct PolicySet {
    cfg: NetworkConfig,
    sharing: Sharing,
    agents: usize,
    actors: Vec<(Params, ActorNet)>,
    /// Learner publication counter of these weights.
    pub version: u64,
    /// Learner step at which these weights were taken.
    pub learner_step: u64,
    device: Device,
}

impl PolicySet {
    /// Untrained actors for `agents` agents, deterministic from `seed` (policy k uses the same seed
    /// as the learner's policy k, so both start identical).
    pub fn init(cfg: &NetworkConfig, sharing: Sharing, agents: usize, seed: u64, device: &Device) -> Result<Self> {
        cfg.validate()?;
        if agents == 0 {
            return Err(Error::Config { field: "agents".into(), problem: "must be at least 1".into() });
        }
        let actors = (0..sharing.policies(agents))
            .map(|k| {
                let params = Policy::init(cfg, policy_seed(seed, k), device)?.params.subset("actor.");
                let actor = ActorNet::from_params(&params, "actor", cfg)?;
                Ok((params, actor))
            })
            .collect::<Result<_>>()?;
        Ok(Self { cfg: cfg.clone(), sharing, agents, actors, version: 0, learner_step: 0, device: device.clone() })
    }

    /// The set of the given learner policies' actors (copies of their current weights).
    pub fn from_policies(cfg: &NetworkConfig, sharing: Sharing, agents: usize, policies: &[Policy]) -> Result<Self> {
        let device = policies.first().map(|p| p.params.device().clone()).unwrap_or(Device::Cpu);
        let mut actors = Vec::with_capacity(policies.len());
        for p in policies {
            let copy = p.params.subset("actor.").deep_clone()?;
            let actor = ActorNet::from_params(&copy, "actor", cfg)?;
            actors.push((copy, actor));
        }
        if actors.len() != sharing.policies(agents) {
            return Err(Error::Mismatch(format!("{} policies for {agents} {sharing} agents", actors.len())));
        }
        Ok(Self { cfg: cfg.clone(), sharing, agents, actors, version: 0, learner_step: 0, device })
    }

    /// Network shapes.
    pub fn config(&self) -> &NetworkConfig {
        &self.cfg
    }

    /// Sharing mode.
    pub fn sharing(&self) -> Sharing {
        self.sharing
    }

    /// Agents the set drives.
    pub fn agents(&self) -> usize {
        self.agents
    }

    /// Policies in the set.
    pub fn len(&self) -> usize {
        self.actors.len()
    }

    /// Never true: a set holds at least one policy.
    pub fn is_empty(&self) -> bool {
        self.actors.is_empty()
    }

    /// ActorNet `k`.
    pub fn actor(&self, k: usize) -> &ActorNet {
        &self.actors[k].1
    }

    /// The device.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Noise-free actions: `obs` holds one row per entry of `agents`; `out[i]` gets agent
    /// `agents[i]`'s action. One forward pass per policy present.
    pub fn act(&self, obs: &[f32], agents: &[u32], out: &mut [f32]) -> Result<()> {
        let od = self.cfg.observation_dim;
        let n = agents.len();
        if obs.len() != n * od || out.len() != n * self.cfg.action_dim {
            return Err(Error::Input(format!(
                "{} observation floats and {} action slots for {n} agents",
                obs.len(),
                out.len()
            )));
        }
        if n == 0 {
            return Ok(());
        }
        if let Some(&a) = agents.iter().find(|&&a| a as usize >= self.agents) {
            return Err(Error::Input(format!("agent {a} is outside this set's {} agents", self.agents)));
        }
        match self.sharing {
            Sharing::Shared => {
                let x = Tensor::from_slice(obs, (n, od), &self.device)?;
                let u: Vec<f32> = self.actors[0].1.forward(&x)?.0.flatten_all()?.to_vec1()?;
                out.copy_from_slice(&u);
            }
            Sharing::Individual => {
                let ad = self.cfg.action_dim;
                let mut rows: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
                for (i, &a) in agents.iter().enumerate() {
                    rows.entry(self.sharing.policy_of(a as usize)).or_default().push(i);
                }
                let mut buf = Vec::new();
                for (k, idx) in rows {
                    buf.clear();
                    for &i in &idx {
                        buf.extend_from_slice(&obs[i * od..(i + 1) * od]);
                    }
                    let u = self.actors[k].1.act(&buf, idx.len(), &self.device)?;
                    for (j, &i) in idx.iter().enumerate() {
                        out[i * ad..(i + 1) * ad].copy_from_slice(&u[j * ad..(j + 1) * ad]);
                    }
                }
            }
        }
        Ok(())
    }

    /// The set as safetensors: tensors `policy.<k>.actor.<layer>.<weight|bias>`, metadata with the
    /// format, version, learner step, sharing, agents and network config.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut tensors = BTreeMap::new();
        for (k, (params, _)) in self.actors.iter().enumerate() {
            for (name, var) in params.iter() {
                tensors.insert(format!("policy.{k}.{name}"), var.as_tensor().clone());
            }
        }
        let mut meta = BTreeMap::new();
        meta.insert("format".to_owned(), FORMAT.to_owned());
        meta.insert("version".to_owned(), self.version.to_string());
        meta.insert("learner_step".to_owned(), self.learner_step.to_string());
        meta.insert("sharing".to_owned(), self.sharing.name().to_owned());
        meta.insert("agents".to_owned(), self.agents.to_string());
        meta.insert("policies".to_owned(), self.actors.len().to_string());
        meta.insert("network".to_owned(), serde_json::to_string(&self.cfg).map_err(|e| Error::Weights(e.to_string()))?);
        to_safetensors(&tensors, &meta)
    }

    /// Reads a set written by [`PolicySet::to_bytes`], checking its format and every tensor's shape.
    pub fn from_bytes(bytes: &[u8], device: &Device) -> Result<Self> {
        let (tensors, meta) = from_safetensors(bytes, device)?;
        let get = |k: &str| meta.get(k).ok_or_else(|| Error::Mismatch(format!("metadata has no {k:?}")));
        if get("format")? != FORMAT {
            return Err(Error::Mismatch(format!("format {:?}, expected {FORMAT:?}", get("format")?)));
        }
        let parse = |k: &str| -> Result<u64> {
            get(k)?.parse().map_err(|_| Error::Mismatch(format!("metadata {k:?} is not a number")))
        };
        let cfg: NetworkConfig = serde_json::from_str(get("network")?).map_err(|e| Error::Mismatch(e.to_string()))?;
        let sharing: Sharing = get("sharing")?.parse()?;
        let agents = parse("agents")? as usize;
        let mut set = Self::init(&cfg, sharing, agents, 0, device)?;
        if parse("policies")? as usize != set.len() {
            return Err(Error::Mismatch(format!("{} policies for {agents} {sharing} agents", get("policies")?)));
        }
        set.load_tensors(&tensors)?;
        set.version = parse("version")?;
        set.learner_step = parse("learner_step")?;
        Ok(set)
    }

    /// Replaces the weights in place from a snapshot of the same shapes (see [`PolicySet::from_bytes`]).
    pub fn update_from_bytes(&mut self, bytes: &[u8]) -> Result<()> {
        let other = Self::from_bytes(bytes, &self.device)?;
        if other.cfg != self.cfg || other.sharing != self.sharing || other.agents != self.agents {
            return Err(Error::Mismatch("the snapshot is for other networks or agents".into()));
        }
        *self = other;
        Ok(())
    }

    fn load_tensors(&self, tensors: &std::collections::HashMap<String, Tensor>) -> Result<()> {
        let mut expected = 0;
        for (k, (params, _)) in self.actors.iter().enumerate() {
            let prefix = format!("policy.{k}.");
            let mine: std::collections::HashMap<String, Tensor> =
                tensors.iter().filter(|(n, _)| n.starts_with(&prefix)).map(|(n, t)| (n.clone(), t.clone())).collect();
            expected += mine.len();
            params.load(&mine, |n| format!("{prefix}{n}"))?;
        }
        if expected != tensors.len() {
            return Err(Error::Mismatch(format!("{} tensors belong to no policy", tensors.len() - expected)));
        }
        Ok(())
    }
}
