//! The learner thread: batches from the samplers, one step each (round-robin over the tables that
//! have one ready with `individual` sharing), priorities sent back, parameters published every K steps,
//! checkpoints every few minutes and at the end.

use crate::checkpoint;
use crate::config::LearnerRoleConfig;
use crate::error::{Error, Result};
use crate::learner::Learner;
use crate::shared::LearnerShared;
use genepi_policy::PolicySet;
use genepi_policy::TrainingInfo;
use genepi_replay::SampledBatch;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// New priorities of sampled items: shard, table, keys, priorities.
pub(crate) type PriorityUpdate = (usize, String, Vec<u64>, Vec<f64>);

/// The learner thread: batches from the samplers, one step each, parameters published every K steps,
/// checkpoints every few minutes and at the end. Returns the final policy set.
pub(crate) fn learner_thread(
    mut learner: Learner,
    mut version: u64,
    mut samplers: Vec<genepi_replay::ShardedSampler>,
    shared: Arc<LearnerShared>,
    cfg: LearnerRoleConfig,
    prio_tx: tokio::sync::mpsc::UnboundedSender<PriorityUpdate>,
) -> (Option<PolicySet>, Result<()>) {
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(cfg.learner.threads()).build() {
        Ok(p) => p,
        Err(e) => return (None, Err(Error::internal("thread pool", e))),
    };
    let checkpoint_every = Duration::from_secs_f64(cfg.checkpoint_every_s.max(1.0));
    let mut last_checkpoint = Instant::now();
    let result = pool.install(|| -> Result<()> {
        let n = samplers.len();
        while !shared.stopping() {
            let k = learner.next_policy();
            let waiting = Instant::now();
            let got: Option<(usize, SampledBatch)> = if n == 1 {
                samplers[0].next_blocking_forever()
            } else {
                // Round-robin over the tables that have a batch ready.
                let mut found = None;
                for j in 0..n {
                    let t = (k + j) % n;
                    if let Some(b) = samplers[t].try_next() {
                        learner.skip_to(t);
                        found = Some(b);
                        break;
                    }
                }
                if found.is_none() {
                    std::thread::sleep(Duration::from_micros(200));
                    shared.counters.sample_wait_us.fetch_add(waiting.elapsed().as_micros() as u64, Ordering::Relaxed);
                    continue;
                }
                found
            };
            shared.counters.sample_wait_us.fetch_add(waiting.elapsed().as_micros() as u64, Ordering::Relaxed);
            let Some((shard, batch)) = got else { break };
            let k = learner.next_policy();
            let weights = cfg.prioritized.then_some(batch.weights.as_slice());
            let m = learner.step(k, &batch.transitions, weights)?;
            if cfg.prioritized {
                let prio = m.sample_loss.iter().map(|&l| l.max(1e-6) as f64).collect();
                let _ = prio_tx.send((shard, cfg.sharing.table_name(k), batch.keys.clone(), prio));
            }
            shared.counters.add_losses(m.critic_loss, m.actor_loss, m.q_mean);
            let steps = learner.steps();
            shared.counters.steps.store(steps, Ordering::Relaxed);
            if steps.is_multiple_of(cfg.publish_every_steps) {
                version += 1;
                shared.params.publish(versioned(&learner, version, &cfg.training)?)?;
            }
            if let Some(dir) = &cfg.checkpoint_dir
                && last_checkpoint.elapsed() >= checkpoint_every
            {
                checkpoint::save(&learner, cfg.agents, version, Some(&cfg.training), &checkpoint::path_in(dir))?;
                last_checkpoint = Instant::now();
                tracing::info!(step = steps, version, "learner checkpoint written");
            }
        }
        Ok(())
    });
    if let Err(e) = &result {
        tracing::error!(error = %e, "learner thread failed");
        shared.request_stop();
    }
    if let Some(dir) = &cfg.checkpoint_dir {
        match checkpoint::save(&learner, cfg.agents, version, Some(&cfg.training), &checkpoint::path_in(dir)) {
            Ok(()) => tracing::info!(step = learner.steps(), version, "final learner checkpoint written"),
            Err(e) => tracing::error!(error = %e, "final learner checkpoint failed"),
        }
    }
    (versioned(&learner, version, &cfg.training).ok(), result)
}

/// The learner's policy set as version `version`, with what it was trained on.
pub(crate) fn versioned(learner: &Learner, version: u64, training: &TrainingInfo) -> Result<PolicySet> {
    let mut set = learner.policy_set()?;
    set.version = version;
    set.training = Some(training.clone());
    Ok(set)
}
