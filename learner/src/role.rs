//! The learner as a process role: samples from every replay shard through the sharded client, trains
//! on a dedicated OS thread ([`crate::thread`]), publishes versioned parameters, serves the `Learner`
//! and `Policy` services, decides when to stop from the evaluator's reports, checkpoints everything
//! needed to continue, and writes the run folder ([`crate::folder`]).

use crate::checkpoint;
pub use crate::config::LearnerRoleConfig;
use crate::error::{Error, Result};
use crate::folder::RunFolder;
use crate::learner::Learner;
use crate::service::LearnerService;
use crate::shared::LearnerShared;
use crate::summary::{StopReason, Summary};
use crate::thread::{PriorityUpdate, learner_thread, versioned};
use genepi_policy::service::PolicyService;
use genepi_proto::Milestone;
use genepi_proto::grpc::{Incoming, MAX_MESSAGE_BYTES, health_reporter, reflection, serve_router};
use genepi_proto::pb::learner_server::LearnerServer;
use genepi_proto::pb::policy_server::PolicyServer;
use genepi_replay::ShardedClient;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Handles to a running learner role.
#[derive(Debug, Clone)]
pub struct LearnerHandle {
    /// Its shared state (steps, versions, summary).
    pub shared: Arc<LearnerShared>,
    /// Counters of its policy service.
    pub policy: Arc<genepi_policy::service::PolicyStats>,
}

fn build_learner(cfg: &LearnerRoleConfig) -> Result<(Learner, u64)> {
    if cfg.resume {
        let dir = cfg
            .checkpoint_dir
            .as_ref()
            .ok_or_else(|| Error::Config { field: "resume".into(), problem: "needs a checkpoint directory".into() })?;
        let path = checkpoint::path_in(dir);
        if !path.exists() {
            // Starting from step 0 when continuing was asked for would silently throw a run away.
            return Err(Error::Config {
                field: "resume".into(),
                problem: format!("there is no learner checkpoint at {}", path.display()),
            });
        }
        let expected = checkpoint::Expected { network: cfg.network.clone(), sharing: cfg.sharing, agents: cfg.agents };
        let (l, v) = checkpoint::load(&path, cfg.learner.clone(), &expected)?;
        tracing::info!(path = %path.display(), step = l.steps(), version = v, "resumed from checkpoint");
        return Ok((l, v));
    }
    Ok((Learner::new(cfg.learner.clone(), cfg.network.clone(), cfg.sharing, cfg.agents, cfg.seed)?, 0))
}

/// Serves the `Learner` and `Policy` services (with health and reflection) on `incoming` until the
/// learner asks to stop.
async fn serve_services(
    cfg: &LearnerRoleConfig,
    shared: &Arc<LearnerShared>,
    policy_service: PolicyService,
    incoming: Incoming,
) -> Result<tokio::task::JoinHandle<std::result::Result<(), tonic::transport::Error>>> {
    let (health, health_service) = health_reporter();
    health.set_serving::<LearnerServer<LearnerService>>().await;
    health.set_serving::<PolicyServer<PolicyService>>().await;
    let reflection =
        reflection(&["genepi.v1.Learner", "genepi.v1.Policy"]).map_err(|e| Error::Server(e.to_string()))?;
    let router = cfg
        .server
        .builder()
        .map_err(Error::Server)?
        .add_service(health_service)
        .add_service(reflection.0)
        .add_service(reflection.1)
        .add_service(
            LearnerServer::new(LearnerService::new(shared.clone()))
                .max_encoding_message_size(MAX_MESSAGE_BYTES)
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
        )
        .add_service(
            PolicyServer::new(policy_service)
                .max_encoding_message_size(MAX_MESSAGE_BYTES)
                .max_decoding_message_size(MAX_MESSAGE_BYTES),
        );
    let mut stop = shared.stop_signal();
    Ok(tokio::spawn(serve_router(router, incoming, async move {
        let _ = stop.wait_for(|s| *s).await;
    })))
}

/// Runs the learner role: serves on `incoming` until it stops (convergence, discrimination or time
/// limit as configured, or `shutdown`), then writes its final checkpoint and run folder. `started`
/// receives the handle as soon as the services are up.
///
/// Shutdown order: the stop is decided here; the samplers are aborted so that the learner thread is not
/// left waiting on replay; the thread writes its final checkpoint and returns the final policy; the
/// services stop (subscribers see the stream end); the run folder is written last, with the summary.
pub async fn run(
    cfg: LearnerRoleConfig,
    replay: ShardedClient,
    incoming: impl Into<Incoming>,
    shutdown: impl Future<Output = ()> + Send,
    started: Option<tokio::sync::oneshot::Sender<LearnerHandle>>,
) -> Result<Summary> {
    cfg.learner.validate()?;
    let (learner, version) = build_learner(&cfg)?;
    let initial = versioned(&learner, version, &cfg.training)?;
    let (eval_tx, mut eval_rx) = tokio::sync::mpsc::unbounded_channel();
    let summary = match (&cfg.run_dir, cfg.resume) {
        (Some(dir), true) => crate::folder::previous_summary(dir, &cfg),
        _ => Summary::new(cfg.agents, cfg.sharing, cfg.seed),
    };
    let shared = LearnerShared::new(initial, summary, replay.clone(), eval_tx)?;
    shared.record.set_criteria(cfg.criteria.clone());
    if let (Some(dir), true) = (&cfg.run_dir, cfg.resume) {
        shared.accounts.restore(crate::folder::previous_accounts(dir));
    }
    let policy_service = PolicyService::new(shared.params.policy());
    if let Some(tx) = started {
        let _ = tx.send(LearnerHandle { shared: shared.clone(), policy: policy_service.stats() });
    }
    let server = serve_services(&cfg, &shared, policy_service, incoming.into()).await?;
    let mut folder = match &cfg.run_dir {
        Some(dir) => Some(RunFolder::open(dir, cfg.config_toml.as_deref(), cfg.resume)?),
        None => None,
    };

    // Samplers, one per table; the learner thread reads them.
    let samplers: Vec<_> = (0..cfg.sharing.policies(cfg.agents))
        .map(|k| replay.sampler(&cfg.sharing.table_name(k), cfg.learner.batch_size, cfg.prefetch))
        .collect();
    let aborts: Vec<_> = samplers.iter().flat_map(|s| s.abort_handles()).collect();
    let (prio_tx, mut prio_rx) = tokio::sync::mpsc::unbounded_channel::<PriorityUpdate>();
    let prio_task = {
        let replay = replay.clone();
        tokio::spawn(async move {
            while let Some((shard, table, keys, prios)) = prio_rx.recv().await {
                if let Err(e) = replay.update_priorities(shard, &table, &keys, &prios).await {
                    tracing::debug!(error = %e, "priority update failed");
                }
            }
        })
    };
    let thread = {
        let (shared, cfg) = (shared.clone(), cfg.clone());
        std::thread::Builder::new()
            .name("learner".into())
            .spawn(move || learner_thread(learner, version, samplers, shared, cfg, prio_tx))
            .map_err(|e| Error::internal("learner thread", e))?
    };

    // Decide when to stop; write metrics rows.
    let start = Instant::now();
    tokio::pin!(shutdown);
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let mut stop_rx = shared.stop_signal();
    let stopped_by = loop {
        tokio::select! {
            _ = &mut shutdown => break StopReason::Shutdown,
            _ = stop_rx.changed() => break StopReason::Error,
            ev = eval_rx.recv() => {
                let Some(mut ev) = ev else { break StopReason::Error };
                let summary = shared.record.summary();
                if let Some(f) = folder.as_mut() {
                    f.keep_milestones(&ev)?;
                    if !ev.milestones.is_empty() {
                        let c = &shared.counters;
                        let mut so_far = summary.clone();
                        so_far.progress(
                            c.elapsed_s(),
                            c.steps.load(Ordering::Relaxed),
                            c.decisions.load(Ordering::Relaxed),
                        );
                        f.write_summary(&so_far)?;
                    }
                    ev.milestone_policy = Vec::new();
                    f.row(&shared, Some(ev)).await?;
                }
                if let Some(milestone) = stop_milestone(&cfg)
                    && summary.reached(milestone)
                {
                    break StopReason::Reached(milestone);
                }
            }
            _ = tick.tick() => {
                // Every second, whether or not an evaluation came.
                if let Some(f) = folder.as_mut() {
                    f.row(&shared, None).await?;
                }
                if cfg.max_duration.is_some_and(|d| start.elapsed() >= d) {
                    break StopReason::TimeLimit;
                }
            }
        }
    };
    tracing::info!(%stopped_by, "learner stopping");
    shared.request_stop();
    for a in &aborts {
        a.abort();
    }
    let (final_set, thread_result) = tokio::task::spawn_blocking(move || thread.join())
        .await
        .map_err(|e| Error::internal("learner thread", e))?
        .map_err(|_| Error::internal("learner thread", "panicked"))?;
    prio_task.abort();
    let _ = tokio::time::timeout(Duration::from_secs(10), server).await;
    let stopped_by = if thread_result.is_err() { StopReason::Error } else { stopped_by };
    let c = &shared.counters;
    let mut summary = shared.record.summary();
    let enveloped = c.enveloped.load(Ordering::Relaxed);
    let share = cfg.training.envelope().map(|_| enveloped as f64 / c.decisions.load(Ordering::Relaxed).max(1) as f64);
    summary.finish(
        stopped_by,
        c.elapsed_s(),
        c.steps.load(Ordering::Relaxed),
        c.decisions.load(Ordering::Relaxed),
        share,
    );
    summary.learner_sample_wait_s = Some(c.sample_wait_us.load(Ordering::Relaxed) as f64 / 1e6);
    summary.learner_threads = Some(cfg.learner.threads());
    if let Some(f) = folder.as_mut() {
        f.row(&shared, None).await?;
        f.finish(final_set.as_ref(), &summary)?;
    }
    thread_result?;
    Ok(summary)
}

/// The milestone whose first passing round ends the run, if any.
fn stop_milestone(cfg: &LearnerRoleConfig) -> Option<Milestone> {
    if cfg.stop_on_qualification {
        Some(Milestone::Qualified)
    } else if cfg.stop_on_discrimination {
        Some(Milestone::Discriminated)
    } else if cfg.stop_on_convergence {
        Some(Milestone::Converged)
    } else {
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::LearnerConfig;
    use genepi_policy::Sharing;

    #[test]
    fn resuming_from_a_checkpoint_that_is_not_there_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let mut c = config();
        (c.resume, c.checkpoint_dir) = (true, Some(dir.path().join("nope")));
        let Err(e) = build_learner(&c) else { panic!("a missing checkpoint must not start from step 0") };
        assert!(e.to_string().contains("resume") && e.to_string().contains("nope"), "{e}");
    }

    fn config() -> LearnerRoleConfig {
        LearnerRoleConfig {
            learner: LearnerConfig::default(),
            network: Default::default(),
            sharing: Sharing::Shared,
            agents: 1,
            seed: 1,
            publish_every_steps: 1,
            prefetch: 1,
            prioritized: false,
            checkpoint_dir: None,
            checkpoint_every_s: 1.0,
            resume: false,
            stop_on_convergence: true,
            stop_on_discrimination: true,
            stop_on_qualification: true,
            max_duration: None,
            run_dir: None,
            config_toml: None,
            training: genepi_policy::service::default_training(),
            server: Default::default(),
            criteria: Default::default(),
        }
    }

    #[test]
    fn qualification_takes_precedence_over_discrimination_and_convergence() {
        let mut c = config();
        assert_eq!(stop_milestone(&c), Some(Milestone::Qualified));
        c.stop_on_qualification = false;
        assert_eq!(stop_milestone(&c), Some(Milestone::Discriminated));
        c.stop_on_discrimination = false;
        assert_eq!(stop_milestone(&c), Some(Milestone::Converged));
        c.stop_on_convergence = false;
        assert_eq!(stop_milestone(&c), None);
    }
}
