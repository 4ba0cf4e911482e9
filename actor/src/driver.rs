//! Who drives an evaluation: the learned policy, the IDM reference, or any other [`Driver`] (the driving
//! test's tests bring deliberately bad ones).

use crate::error::Result;
use genepi_policy::PolicySet;
use genepi_sim::{DriverState, Idm, Layout};

/// Chooses actions for drivers described physically.
pub trait Driver {
    /// A short name for tables and files (`policy`, `idm`, …).
    fn name(&self) -> String;

    /// One action `u ∈ [−1, 1]` (acceleration = u × the road's limit) per driver: `states[k]` is driver
    /// k's state and `agents[k]` its agent id (for a policy set with one policy per agent).
    fn act(&mut self, states: &[DriverState], agents: &[u32], out: &mut [f32]) -> Result<()>;

    /// The observation layout whose zone speeds it reads, when it reads them (a policy); the road must
    /// build that layout's zones.
    fn layout(&self) -> Option<Layout> {
        None
    }

    /// `(actions answered, of those lowered by a safety envelope)` so far, for a driver with one.
    fn envelope_counts(&self) -> Option<(u64, u64)> {
        None
    }
}

/// The learned policy, noise-free, fed through the one observation function of its layout, its answers
/// capped by its safety envelope when it drives with one.
#[derive(Debug)]
pub struct PolicyDriver<'a> {
    set: &'a PolicySet,
    obs: Vec<f32>,
    ids: Vec<u32>,
    /// Actions answered.
    pub decisions: u64,
    /// Of those, the ones the safety envelope lowered.
    pub enveloped: u64,
}

impl<'a> PolicyDriver<'a> {
    /// Drives with `set` (agent ids are taken modulo its agents).
    pub fn new(set: &'a PolicySet) -> Self {
        Self { set, obs: Vec::new(), ids: Vec::new(), decisions: 0, enveloped: 0 }
    }

    /// The share of its answers the envelope lowered (0 before any).
    pub fn envelope_share(&self) -> f32 {
        self.enveloped as f32 / self.decisions.max(1) as f32
    }
}

impl Driver for PolicyDriver<'_> {
    fn name(&self) -> String {
        format!("policy v{}", self.set.version)
    }

    fn layout(&self) -> Option<Layout> {
        Some(self.set.layout())
    }

    fn envelope_counts(&self) -> Option<(u64, u64)> {
        self.set.envelope().map(|_| (self.decisions, self.enveloped))
    }

    fn act(&mut self, states: &[DriverState], agents: &[u32], out: &mut [f32]) -> Result<()> {
        let n = self.set.agents() as u32;
        self.ids.clear();
        self.ids.extend(agents.iter().map(|&a| a % n));
        let capped = self.set.act_states(states, &self.ids, out, &mut self.obs)?;
        self.decisions += states.len() as u64;
        self.enveloped += capped as u64;
        Ok(())
    }
}

/// Intelligent Driver Model drivers (the human-driver reference), on a road whose action +1 means
/// `max_acceleration` m/s².
#[derive(Debug, Clone)]
pub struct IdmDriver {
    /// The model's parameters.
    pub idm: Idm,
    /// The road's acceleration limit, m/s².
    pub max_acceleration: f32,
}

impl Driver for IdmDriver {
    fn name(&self) -> String {
        "idm".into()
    }

    fn act(&mut self, states: &[DriverState], _agents: &[u32], out: &mut [f32]) -> Result<()> {
        for (o, s) in out.iter_mut().zip(states) {
            *o = self.idm.action(s, self.max_acceleration);
        }
        Ok(())
    }
}
