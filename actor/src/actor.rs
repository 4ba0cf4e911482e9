//! [`Actor`]: road segments driven by a local copy of the policy set plus Gaussian exploration noise,
//! every vehicle of every segment in one batched forward pass per decision, and an N-step writer per
//! agent.

use crate::decision::DecisionBatch;
use crate::error::{Error, Result};
use crate::layout::build_segments;
use crate::nstep::{Decision, NStepWriter};
use genepi_policy::PolicySet;
use genepi_proto::Transitions;
use genepi_sim::safety::cap_at;
use genepi_sim::{EpisodeMetrics, OBS_DIM, Observation, Segment, SegmentConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Acting settings (docs/ALGORITHM.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActorConfig {
    /// Standard deviation of the Gaussian noise added to u before clipping to [−1, 1].
    pub sigma: f32,
    /// N of the N-step returns.
    pub n_step: usize,
    /// γ (paper: 0.85).
    pub discount: f32,
    /// Vehicles per segment at most; more agents spread over more segments.
    pub max_vehicles_per_segment: usize,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self { sigma: 0.3, n_step: 5, discount: 0.85, max_vehicles_per_segment: 100 }
    }
}

impl ActorConfig {
    /// Refuses values that cannot act.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, problem: String| Err(Error::Config { field: field.into(), problem });
        if !(self.sigma.is_finite() && self.sigma >= 0.0) {
            return bad("sigma", format!("{} must be ≥ 0", self.sigma));
        }
        if self.n_step == 0 {
            return bad("n_step", "must be at least 1".into());
        }
        if !(self.discount.is_finite() && (0.0..=1.0).contains(&self.discount)) {
            return bad("discount", format!("{} must be in [0, 1]", self.discount));
        }
        if self.max_vehicles_per_segment == 0 {
            return bad("max_vehicles_per_segment", "must be at least 1".into());
        }
        Ok(())
    }
}

/// Refuses a policy set that reads another observation layout than `segment` builds.
fn check_layout(segment: &SegmentConfig, policy: &PolicySet) -> Result<()> {
    let (road, own) = (segment.observation.layout, policy.layout());
    if road == own {
        Ok(())
    } else {
        Err(Error::Config {
            field: "observation.layout".into(),
            problem: format!("the road builds observation layout {road}, and the policy set reads layout {own}"),
        })
    }
}

/// The acting loop of one actor: its segments, its agents' writers, and the transitions they wrote.
#[derive(Debug)]
pub struct Actor {
    cfg: ActorConfig,
    segments: Vec<Segment>,
    /// Global agent id of slot 0 of each segment.
    offsets: Vec<u32>,
    first_agent: u32,
    writers: Vec<NStepWriter>,
    policy: PolicySet,
    rng: ChaCha8Rng,
    // Per-decision scratch, reused.
    batch: DecisionBatch<Observation>,
    seg_actions: Vec<Vec<f32>>,
    /// Written transitions per policy of the set, waiting to be sent.
    pending: Vec<Transitions>,
    episodes: Vec<EpisodeMetrics>,
    decisions: u64,
    /// Decisions whose action the safety envelope lowered.
    enveloped: u64,
    /// Per gathered vehicle of the current decision: its safe action under the envelope.
    safe: Vec<Option<f32>>,
    /// Per gathered vehicle of the current decision: the reward the envelope's intervention costs it.
    penalties: Vec<f32>,
}

impl Actor {
    /// An actor for agents `first_agent .. first_agent + agents` of a run whose segments look like
    /// `segment`, driven by `policy` (which covers every agent of the run); `seed` drives its roads and
    /// noise.
    pub fn new(
        cfg: ActorConfig,
        segment: &SegmentConfig,
        first_agent: u32,
        agents: usize,
        policy: PolicySet,
        seed: u64,
    ) -> Result<Self> {
        cfg.validate()?;
        if agents == 0 {
            return Err(Error::Config { field: "agents".into(), problem: "must be at least 1".into() });
        }
        check_layout(segment, &policy)?;
        if first_agent as usize + agents > policy.agents() {
            return Err(Error::Config {
                field: "agents".into(),
                problem: format!("agents {first_agent}.. + {agents} exceed the policy set's {}", policy.agents()),
            });
        }
        let (segments, offsets) =
            build_segments(agents, cfg.max_vehicles_per_segment, first_agent, seed, |_| segment.clone())?;
        let writers = (0..agents as u32).map(|a| NStepWriter::new(first_agent + a, cfg.n_step, cfg.discount)).collect();
        let seg_actions = segments.iter().map(|s| vec![0.0; s.agents()]).collect();
        let pending = (0..policy.len()).map(|_| Transitions::with_capacity(OBS_DIM, 1, 256)).collect();
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0A17_0000_0000_0001),
            cfg,
            segments,
            offsets,
            first_agent,
            writers,
            policy,
            batch: DecisionBatch::new(),
            seg_actions,
            pending,
            episodes: Vec::new(),
            decisions: 0,
            enveloped: 0,
            safe: Vec::new(),
            penalties: Vec::new(),
        })
    }

    /// The policy set it acts with.
    pub fn policy(&self) -> &PolicySet {
        &self.policy
    }

    /// Replaces the policy set (a newer version from the learner).
    pub fn set_policy(&mut self, policy: PolicySet) -> Result<()> {
        if policy.agents() != self.policy.agents() || policy.len() != self.policy.len() {
            return Err(Error::Config { field: "policy".into(), problem: "the new set is for other agents".into() });
        }
        check_layout(self.segments[0].config(), &policy)?;
        self.policy = policy;
        Ok(())
    }

    /// Agent decisions made so far.
    pub fn decisions(&self) -> u64 {
        self.decisions
    }

    /// Of those, the ones whose action the safety envelope lowered.
    pub fn enveloped(&self) -> u64 {
        self.enveloped
    }

    /// Its segments.
    pub fn segments(&self) -> &[Segment] {
        &self.segments
    }

    /// One decision on every segment: one batched forward pass for every vehicle on the road, noise,
    /// the physics, and the N-step writers. Returns the agent decisions made.
    pub fn step(&mut self) -> Result<usize> {
        let b = &mut self.batch;
        b.gather_observations(&self.segments, &self.offsets);
        b.act(&self.policy)?;
        // Each vehicle's safe action, once: for the intervention penalty (what the noise-free action asks
        // beyond the envelope) and for the executed action, the enveloped one, which replay stores.
        self.safe.clear();
        if let Some(e) = self.policy.envelope() {
            let segments = &self.segments;
            self.safe.extend(b.places.iter().map(|&(s, slot)| e.safe_action(segments[s].driver_state(slot))));
        }
        let penalty = self.policy.training.as_ref().map_or(0.0, |t| t.safety.intervention_penalty);
        self.penalties.clear();
        let sigma = self.cfg.sigma;
        for (i, u) in b.actions.iter_mut().enumerate() {
            let safe = self.safe.get(i).copied().flatten();
            self.penalties.push(safe.map_or(0.0, |safe| penalty * (*u - safe).max(0.0)));
            let z: f32 = self.rng.sample(StandardNormal);
            let (capped, bound) = cap_at(safe, (*u + sigma * z).clamp(-1.0, 1.0));
            *u = capped;
            self.enveloped += bound as u64;
        }
        b.scatter(&mut self.seg_actions);
        let n = b.len();
        for (s, seg) in self.segments.iter_mut().enumerate() {
            let info = seg.step(&self.seg_actions[s])?;
            if info.episode_ended
                && let Some(m) = seg.last_episode()
            {
                let mut m = m.clone();
                for a in &mut m.agents {
                    a.agent += self.offsets[s];
                }
                self.episodes.push(m);
            }
        }
        let version = self.policy.version;
        let sharing = self.policy.sharing();
        let b = &self.batch;
        for (i, &(s, slot)) in b.places.iter().enumerate() {
            let o = self.segments[s].outcomes()[slot];
            if !o.acted {
                continue;
            }
            let agent = b.ids[i];
            let out = &mut self.pending[sharing.policy_of(agent as usize)];
            let d = Decision {
                obs: &b.inputs[i],
                action: b.actions[i],
                version,
                reward: o.reward - self.penalties[i],
                end: o.end,
                next_obs: &o.next_observation,
            };
            self.writers[(agent - self.first_agent) as usize].push(d, out);
        }
        self.decisions += n as u64;
        Ok(n)
    }

    /// Transitions written for policy `k` and not yet taken.
    pub fn pending(&self, k: usize) -> &Transitions {
        &self.pending[k]
    }

    /// Transitions waiting, over every policy.
    pub fn pending_len(&self) -> usize {
        self.pending.iter().map(Transitions::len).sum()
    }

    /// Takes the transitions written for policy `k`, leaving an empty batch with the same capacity.
    pub fn take_pending(&mut self, k: usize) -> Transitions {
        let cap = self.pending[k].reward.capacity().max(64);
        std::mem::replace(&mut self.pending[k], Transitions::with_capacity(OBS_DIM, 1, cap))
    }

    /// Episodes finished since the last call, with global agent ids.
    pub fn take_episodes(&mut self) -> Vec<EpisodeMetrics> {
        std::mem::take(&mut self.episodes)
    }
}
