//! The lockstep trainer: the actor and the learner taking turns on the calling thread, bit-for-bit
//! reproducible from the seed (for tests and reproducible experiments). The same actor, table and
//! learner types as [`crate::embedded`], without gRPC or threads.

use crate::config::Config;
use crate::error::{Error, Result};
use genepi_actor::Actor;
use genepi_learner::Learner;
use genepi_policy::PolicySet;
use genepi_replay::{SampledBatch, Table};
use std::time::Duration;

/// Trains for `steps` learner steps with the actor and the learner taking turns on the calling thread:
/// bit-for-bit reproducible from the seed on one machine (the threaded [`train`] is not, since its
/// interleaving depends on timing; machines whose matrix kernels differ, AVX-512 or AVX2, sum in other
/// orders and follow other trajectories). The rate limiter still sets how many transitions each step
/// waits for. Returns the final policy set.
pub fn lockstep(cfg: &Config, steps: u64) -> Result<PolicySet> {
    Ok(lockstep_until(cfg, steps, steps.max(1), |_, _| Ok(false))?.1)
}

/// [`lockstep`] for at most `max_steps` steps that hands the policy set to `done` every `every` steps
/// and stops as soon as it returns true. Returns the steps taken and the last policy set. The
/// trajectory is the same as [`lockstep`]'s for the same seed: looking does not change the run.
pub fn lockstep_until(
    cfg: &Config,
    max_steps: u64,
    every: u64,
    mut done: impl FnMut(u64, &PolicySet) -> Result<bool>,
) -> Result<(u64, PolicySet)> {
    if every == 0 {
        return Err(Error::Flag { flag: "lockstep_until: every".into(), problem: "must be at least 1".into() });
    }
    let steps = max_steps;
    cfg.validate_training()?;
    let run = &cfg.run;
    let segment = cfg.segment();
    let mut learner = Learner::new(cfg.learner.clone(), cfg.network.clone(), run.sharing, run.agents, run.seed)?;
    let initial = learner.policy_set()?;
    let tables: Vec<Table> = (0..initial.len())
        .map(|k| {
            Ok(Table::new(cfg.replay.table(run.sharing.table_name(k), &cfg.network), run.seed.wrapping_add(k as u64))?)
        })
        .collect::<Result<_>>()?;
    let mut actor = Actor::new(cfg.actor.clone(), &segment, 0, run.agents, initial, run.seed)?;
    let (od, ad) = (cfg.network.observation_dim, cfg.network.action_dim);
    let mut batch = SampledBatch::with_capacity(od, ad, cfg.learner.batch_size);
    let weighted = matches!(cfg.replay.sampler, genepi_replay::SamplerConfig::Prioritized { .. });
    let mut version = 0;
    let mut leftovers: Vec<Option<(genepi_proto::Transitions, usize)>> = vec![None; tables.len()];
    while learner.steps() < steps {
        let k = learner.next_policy();
        while !tables[k].try_sample_into(cfg.learner.batch_size, &mut batch, Duration::ZERO)? {
            actor.step()?;
            for (j, table) in tables.iter().enumerate() {
                let (b, from) = match leftovers[j].take() {
                    Some(l) => l,
                    None if !actor.pending(j).is_empty() => (actor.take_pending(j), 0),
                    None => continue,
                };
                let next = table.insert_some(&b, from, Duration::ZERO)?;
                if next < b.len() {
                    leftovers[j] = Some((b, next));
                }
            }
        }
        let m = learner.step(k, &batch.transitions, weighted.then_some(batch.weights.as_slice()))?;
        if weighted {
            let prio: Vec<f64> = m.sample_loss.iter().map(|&l| l.max(1e-6) as f64).collect();
            tables[k].update_priorities(&batch.keys, &prio)?;
        }
        if learner.steps().is_multiple_of(run.publish_every_steps) {
            version += 1;
            let mut set = learner.policy_set()?;
            set.version = version;
            actor.set_policy(set)?;
        }
        if learner.steps() < steps && learner.steps().is_multiple_of(every) {
            let mut set = learner.policy_set()?;
            set.version = version;
            set.training = Some(cfg.training_info());
            if done(learner.steps(), &set)? {
                return Ok((learner.steps(), set));
            }
        }
    }
    let mut set = learner.policy_set()?;
    set.version = version;
    set.training = Some(cfg.training_info());
    done(learner.steps(), &set)?;
    Ok((learner.steps(), set))
}
