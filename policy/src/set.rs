//! Policy sets: which network drives which agent, and their weights as versioned safetensors.
//!
//! `shared` (GENEPI): one policy for every agent. `individual` (the paper's decentralized baseline):
//! one policy per agent. Both act through [`PolicySet::act`], one forward pass per policy present.

use crate::build::BuildInfo;
use crate::config::NetworkConfig;
use crate::error::{Error, Result};
use crate::monotone::actor_constraints;
use crate::network::{ActorNet, CriticNet};
use crate::params::{Params, from_safetensors, to_safetensors};
use crate::sharing::{Sharing, policy_seed};
use candle_core::{Device, Tensor};
use genepi_sim::{DriverState, Envelope, Layout, OBS_DIM, SafetyConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The most states [`PolicySet::act`] passes through a network at once: enough rows for full-speed
/// matrix kernels, few enough that activations stay a few MiB.
pub const ACT_CHUNK_ROWS: usize = 4096;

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

/// Largest weight magnitude a policy file may hold.
pub const MAX_WEIGHT: f32 = 1e4;

/// The format tag of a policy file.
const FORMAT: &str = "genepi.policy.v1";
/// The one safetensors metadata key of a policy file; its value is a JSON [`Header`].
const META_KEY: &str = "genepi";

/// What a policy file says about its tensors.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u64,
    learner_step: u64,
    sharing: Sharing,
    agents: usize,
    policies: usize,
    network: NetworkConfig,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    training: Option<TrainingInfo>,
    /// The genepi version and git commit that wrote the weights (absent in files of older builds).
    #[serde(default, flatten, skip_serializing_if = "Option::is_none")]
    build: Option<BuildInfo>,
}

/// What a policy was trained on, so that a server can describe it and turn actions into physics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainingInfo {
    /// Scenario name (`default`, ...).
    pub scenario: String,
    /// Speed limit of the training road, m/s (scales the observation).
    pub speed_limit: f32,
    /// Acceleration of an action of +1, m/s².
    pub max_acceleration: f32,
    /// Seconds between decisions.
    pub decision_interval_s: f32,
    /// The observation layout its networks read (files written before layouts were recorded: 2).
    #[serde(default = "layout_of_older_files")]
    pub observation_layout: Layout,
    /// The safety envelope it drives with (files written before it existed: off).
    #[serde(default)]
    pub safety: SafetyConfig,
}

/// The layout of policy files written before the layout was recorded.
fn layout_of_older_files() -> Layout {
    Layout::PaperFloor
}

impl TrainingInfo {
    /// What a policy trained on `road` in scenario `scenario`, observing `layout` and driving with
    /// `safety`, was trained on.
    pub fn of_road(scenario: &str, road: &genepi_sim::RoadConfig, layout: Layout, safety: SafetyConfig) -> Self {
        Self {
            scenario: scenario.to_owned(),
            speed_limit: road.speed_limit,
            max_acceleration: road.max_acceleration,
            decision_interval_s: road.decision_interval_s,
            observation_layout: layout,
            safety,
        }
    }

    /// The envelope it drives with, when on.
    pub fn envelope(&self) -> Option<Envelope> {
        self.safety.envelope(self.decision_interval_s, self.max_acceleration)
    }
}

/// Caps `actions[i]` of `states[i]` with `envelope`; returns how many it lowered.
fn cap_all(envelope: &Envelope, states: &[DriverState], actions: &mut [f32]) -> usize {
    let mut bound = 0;
    for (u, s) in actions.iter_mut().zip(states) {
        let (capped, b) = envelope.cap(s, *u);
        *u = capped;
        bound += b as usize;
    }
    bound
}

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
    /// What it was trained on, when known.
    pub training: Option<TrainingInfo>,
    /// The build that trained it: this build for a new set, the file's for a loaded one (`None` for
    /// files of builds before version metadata).
    pub build: Option<BuildInfo>,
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
        Ok(Self::new(cfg, sharing, agents, actors, device.clone()))
    }

    /// A set of `actors` at version 0, made by this build.
    fn new(
        cfg: &NetworkConfig,
        sharing: Sharing,
        agents: usize,
        actors: Vec<(Params, ActorNet)>,
        device: Device,
    ) -> Self {
        Self {
            cfg: cfg.clone(),
            sharing,
            agents,
            actors,
            version: 0,
            learner_step: 0,
            training: None,
            build: Some(BuildInfo::current()),
            device,
        }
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
        Ok(Self::new(cfg, sharing, agents, actors, device))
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

    /// The observation layout its networks read. A set that does not say (new, or of an older file): 3 for
    /// a monotone actor (only layout 3 has monotone features), else 2.
    pub fn layout(&self) -> Layout {
        match &self.training {
            Some(t) => t.observation_layout,
            None if self.cfg.monotone() => Layout::Monotone,
            None => layout_of_older_files(),
        }
    }

    /// The safety envelope its actions pass through, when on.
    pub fn envelope(&self) -> Option<Envelope> {
        self.training.as_ref().and_then(TrainingInfo::envelope)
    }

    /// Turns the envelope on or off for this copy (the raw policy's figures beside the enveloped ones);
    /// a set without training info gets the default road's.
    pub fn set_envelope(&mut self, on: bool) {
        let layout = self.layout();
        let t = self.training.get_or_insert_with(|| {
            TrainingInfo::of_road("default", &genepi_sim::RoadConfig::default(), layout, SafetyConfig::default())
        });
        t.safety.envelope = on;
    }

    /// Noise-free actions of drivers given physically: each state through its layout's observation,
    /// one forward pass per policy, then the envelope when on (`out[i]` for `states[i]`, agent
    /// `agents[i]`). Returns how many actions the envelope lowered.
    pub fn act_states(
        &self,
        states: &[DriverState],
        agents: &[u32],
        out: &mut [f32],
        obs: &mut Vec<f32>,
    ) -> Result<usize> {
        let layout = self.layout();
        obs.clear();
        obs.reserve(states.len() * OBS_DIM);
        for s in states {
            obs.extend_from_slice(&layout.observe(s));
        }
        self.act(obs, agents, out)?;
        Ok(match self.envelope() {
            Some(e) => cap_all(&e, states, out),
            None => 0,
        })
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
                // In chunks: a batch of tens of thousands of states (the driving test's probes, a
                // client's large request) would otherwise hold every layer's activations at once.
                let ad = self.cfg.action_dim;
                for (o, u) in obs.chunks(ACT_CHUNK_ROWS * od).zip(out.chunks_mut(ACT_CHUNK_ROWS * ad)) {
                    let x = Tensor::from_slice(o, (o.len() / od, od), &self.device)?;
                    let a: Vec<f32> = self.actors[0].1.forward(&x)?.0.flatten_all()?.to_vec1()?;
                    u.copy_from_slice(&a);
                }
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
        let header = Header {
            format: FORMAT.to_owned(),
            version: self.version,
            learner_step: self.learner_step,
            sharing: self.sharing,
            agents: self.agents,
            policies: self.actors.len(),
            network: self.cfg.clone(),
            training: self.training.clone(),
            build: self.build.clone(),
        };
        // One metadata entry: safetensors keeps metadata in a hash map, whose order would make the
        // bytes differ from run to run.
        let mut meta = BTreeMap::new();
        meta.insert(META_KEY.to_owned(), serde_json::to_string(&header).map_err(|e| Error::Weights(e.to_string()))?);
        to_safetensors(&tensors, &meta)
    }

    /// Reads a set written by [`PolicySet::to_bytes`], checking its format and every tensor's shape.
    pub fn from_bytes(bytes: &[u8], device: &Device) -> Result<Self> {
        let (tensors, meta) = from_safetensors(bytes, device)?;
        let json = meta.get(META_KEY).ok_or_else(|| Error::Mismatch(format!("metadata has no {META_KEY:?} entry")))?;
        let h: Header = serde_json::from_str(json).map_err(|e| Error::Mismatch(format!("bad metadata: {e}")))?;
        if h.format != FORMAT {
            return Err(Error::Mismatch(format!("format {:?}, expected {FORMAT:?}", h.format)));
        }
        let mut set = Self::init(&h.network, h.sharing, h.agents, 0, device)?;
        if h.policies != set.len() {
            return Err(Error::Mismatch(format!("{} policies for {} {} agents", h.policies, h.agents, h.sharing)));
        }
        // No trained actor has weights this large; they would overflow to non-finite actions.
        for (name, t) in &tensors {
            let max = t.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
            if max > MAX_WEIGHT {
                return Err(Error::Weights(format!(
                    "tensor {name:?} holds a weight of magnitude {max}, above {MAX_WEIGHT}"
                )));
            }
        }
        set.load_tensors(&tensors)?;
        set.check_signs()?;
        set.version = h.version;
        set.learner_step = h.learner_step;
        set.training = h.training;
        set.build = h.build;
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

    /// Refuses a monotone set whose weights break a sign (the file could not guarantee monotonicity).
    fn check_signs(&self) -> Result<()> {
        let constraints = actor_constraints(&self.cfg);
        for (k, (params, _)) in self.actors.iter().enumerate() {
            for (name, signs) in &constraints {
                let w: Vec<f32> = params.get(&format!("actor.{name}"))?.as_tensor().flatten_all()?.to_vec1()?;
                if let Some((r, c, x)) = signs.violation(&w) {
                    return Err(Error::Weights(format!(
                        "tensor \"policy.{k}.actor.{name}\" holds {x} at [{r}, {c}], against the sign {} that the \
                         monotone actor's input there needs",
                        signs.signs[r]
                    )));
                }
            }
        }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_longer_than_a_chunk_gets_the_answers_of_its_rows_alone() {
        let dev = Device::Cpu;
        let cfg = NetworkConfig::default();
        let set = PolicySet::init(&cfg, Sharing::Shared, 3, 5, &dev).unwrap();
        let (od, n) = (cfg.observation_dim, 2 * ACT_CHUNK_ROWS + 17);
        // Deterministic observations in [-1, 1].
        let obs: Vec<f32> = (0..n * od).map(|i| ((i * 7919 % 2001) as f32 / 1000.0) - 1.0).collect();
        let agents: Vec<u32> = (0..n as u32).map(|i| i % 3).collect();
        let mut batch = vec![0.0; n * cfg.action_dim];
        set.act(&obs, &agents, &mut batch).unwrap();
        for i in (0..n).step_by(97).chain([ACT_CHUNK_ROWS - 1, ACT_CHUNK_ROWS, n - 1]) {
            let mut one = vec![0.0; cfg.action_dim];
            set.act(&obs[i * od..(i + 1) * od], &agents[i..=i], &mut one).unwrap();
            for (a, b) in one.iter().zip(&batch[i * cfg.action_dim..]) {
                assert!((a - b).abs() <= 1e-5, "row {i}: alone {a}, in the batch {b}");
            }
        }
    }

    #[test]
    fn corrupt_or_non_finite_weights_are_refused() {
        let dev = Device::Cpu;
        let set = PolicySet::init(&NetworkConfig::default(), Sharing::Shared, 2, 3, &dev).unwrap();
        let good = set.to_bytes().unwrap();
        assert!(PolicySet::from_bytes(&good, &dev).is_ok());
        let mut flipped = good.clone();
        let n = flipped.len();
        flipped[n - 5] ^= 0x01;
        let e = PolicySet::from_bytes(&flipped, &dev).unwrap_err().to_string();
        assert!(e.contains("checksum"), "{e}");
        // A NaN written with a matching checksum (a diverged run, not a damaged file).
        let (mut tensors, meta) = crate::params::from_safetensors(&good, &dev).unwrap();
        let name = tensors.keys().find(|k| k.ends_with("bias")).unwrap().clone();
        let t = &tensors[&name];
        let mut v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        v[0] = f32::NAN;
        let nan = Tensor::from_vec(v, t.shape(), &dev).unwrap();
        tensors.insert(name.clone(), nan);
        let bytes = crate::params::to_safetensors(&tensors.into_iter().collect(), &meta).unwrap();
        let e = PolicySet::from_bytes(&bytes, &dev).unwrap_err().to_string();
        assert!(e.contains("NaN") && e.contains(&name), "{e}");
        assert!(PolicySet::from_bytes(b"\xff\xff\xff\xff\xff\xff\xff\x7f", &dev).is_err());
        // Finite but huge weights (found by fuzzing) overflow to NaN actions: refused too.
        let (mut tensors, meta) = crate::params::from_safetensors(&good, &dev).unwrap();
        let name = tensors.keys().find(|k| k.ends_with("weight")).unwrap().clone();
        let huge = (tensors[&name].clone() * 1e30).unwrap();
        tensors.insert(name.clone(), huge);
        let bytes = crate::params::to_safetensors(&tensors.into_iter().collect(), &meta).unwrap();
        let e = PolicySet::from_bytes(&bytes, &dev).unwrap_err().to_string();
        assert!(e.contains("magnitude") && e.contains(&name), "{e}");
    }

    #[test]
    fn actions_stay_in_the_unit_interval_even_for_wild_inputs() {
        let dev = Device::Cpu;
        // A large output layer, so that tanh saturates.
        let cfg = NetworkConfig { actor_output_init: 1.0, ..Default::default() };
        let set = PolicySet::init(&cfg, Sharing::Shared, 4, 3, &dev).unwrap();
        let obs: Vec<f32> = (0..4 * 11).map(|i| if i % 2 == 0 { 1e4 } else { -1e4 }).collect();
        let mut u = vec![0.0; 4];
        set.act(&obs, &[0, 1, 2, 3], &mut u).unwrap();
        assert!(u.iter().all(|x| x.is_finite() && (-1.0..=1.0).contains(x)), "{u:?}");
    }

    #[test]
    fn save_load_round_trip_gives_identical_actions() {
        let dev = Device::Cpu;
        let cfg = NetworkConfig::default();
        for sharing in [Sharing::Shared, Sharing::Individual] {
            let mut set = PolicySet::init(&cfg, sharing, 3, 11, &dev).unwrap();
            set.version = 42;
            set.learner_step = 4200;
            let bytes = set.to_bytes().unwrap();
            let back = PolicySet::from_bytes(&bytes, &dev).unwrap();
            assert_eq!((back.version, back.learner_step, back.sharing(), back.agents()), (42, 4200, sharing, 3));
            let obs: Vec<f32> = (0..3 * 11).map(|i| (i as f32 * 0.37).sin()).collect();
            let (mut a, mut b) = (vec![0.0; 3], vec![0.0; 3]);
            set.act(&obs, &[0, 1, 2], &mut a).unwrap();
            back.act(&obs, &[0, 1, 2], &mut b).unwrap();
            assert_eq!(a, b, "{sharing}");
        }
    }

    #[test]
    fn initialisation_is_deterministic_from_the_seed() {
        let dev = Device::Cpu;
        let cfg = NetworkConfig::default();
        let bytes = |seed| PolicySet::init(&cfg, Sharing::Shared, 1, seed, &dev).unwrap().to_bytes().unwrap();
        assert_eq!(bytes(5), bytes(5));
        assert_ne!(bytes(5), bytes(6));
        // Individual policies differ from each other.
        let set = PolicySet::init(&cfg, Sharing::Individual, 2, 5, &dev).unwrap();
        let obs = vec![0.5f32; 2 * 11];
        let mut u = vec![0.0; 2];
        set.act(&obs, &[0, 1], &mut u).unwrap();
        assert_ne!(u[0], u[1]);
    }

    #[test]
    fn mismatched_weights_are_refused() {
        let dev = Device::Cpu;
        let set = PolicySet::init(&NetworkConfig::default(), Sharing::Shared, 2, 1, &dev).unwrap();
        let bytes = set.to_bytes().unwrap();
        assert!(PolicySet::from_bytes(&bytes[..bytes.len() / 2], &dev).is_err(), "truncated");
        assert!(PolicySet::from_bytes(b"not safetensors", &dev).is_err());
        let small =
            PolicySet::init(&NetworkConfig { hidden: 8, ..Default::default() }, Sharing::Shared, 2, 1, &dev).unwrap();
        let mut target = set.clone();
        assert!(target.update_from_bytes(&small.to_bytes().unwrap()).is_err(), "other shapes");
        let mut out = vec![0.0; 1];
        assert!(set.act(&[0.0; 11], &[5], &mut out).is_err(), "agent outside the set");
        assert!(set.act(&[0.0; 10], &[0], &mut out).is_err(), "short observation");
    }
}
