//! Who drives an evaluation: the learned policy, the IDM reference, or any other [`Driver`] (the driving
//! test's tests bring deliberately bad ones).

use crate::error::Result;
use genepi_policy::PolicySet;
use genepi_sim::{DriverState, Idm, OBS_DIM, observe};

/// Chooses actions for drivers described physically.
pub trait Driver {
    /// A short name for tables and files (`policy`, `idm`, …).
    fn name(&self) -> String;

    /// One action `u ∈ [−1, 1]` (acceleration = u × the road's limit) per driver: `states[k]` is driver
    /// k's state and `agents[k]` its agent id (for a policy set with one policy per agent).
    fn act(&mut self, states: &[DriverState], agents: &[u32], out: &mut [f32]) -> Result<()>;
}

/// The learned policy, noise-free, fed through the one observation function.
#[derive(Debug)]
pub struct PolicyDriver<'a> {
    set: &'a PolicySet,
    obs: Vec<f32>,
    ids: Vec<u32>,
}

impl<'a> PolicyDriver<'a> {
    /// Drives with `set` (agent ids are taken modulo its agents).
    pub fn new(set: &'a PolicySet) -> Self {
        Self { set, obs: Vec::new(), ids: Vec::new() }
    }
}

impl Driver for PolicyDriver<'_> {
    fn name(&self) -> String {
        format!("policy v{}", self.set.version)
    }

    fn act(&mut self, states: &[DriverState], agents: &[u32], out: &mut [f32]) -> Result<()> {
        self.obs.clear();
        self.obs.reserve(states.len() * OBS_DIM);
        for s in states {
            self.obs.extend_from_slice(&observe(s));
        }
        let n = self.set.agents() as u32;
        self.ids.clear();
        self.ids.extend(agents.iter().map(|&a| a % n));
        Ok(self.set.act(&self.obs, &self.ids, out)?)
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
