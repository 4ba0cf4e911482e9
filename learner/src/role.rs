//! The learner as a process role: samples from every replay shard through the sharded client, trains
//! on a dedicated OS thread, publishes versioned parameters, serves the `Learner` and `Policy`
//! services, decides convergence from the evaluator's reports, checkpoints everything needed to
//! continue, and writes the run folder.

use crate::checkpoint;
use crate::config::LearnerConfig;
use crate::error::{Error, Result};
use crate::learner::Learner;
use crate::policy_service::PolicyService;
use crate::run::{MetricsRow, MetricsWriter, Summary};
use crate::service::{LearnerService, LearnerShared};
use genepi_policy::{NetworkConfig, PolicySet, Sharing, TrainingInfo};
use genepi_proto::access::ServerOptions;
use genepi_proto::grpc::{Incoming, MAX_MESSAGE_BYTES, health_reporter, reflection, serve_router};
use genepi_proto::pb;
use genepi_proto::pb::learner_server::LearnerServer;
use genepi_proto::pb::policy_server::PolicyServer;
use genepi_replay::{SampledBatch, ShardedClient};
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Settings of the learner role.
#[derive(Debug, Clone)]
pub struct LearnerRoleConfig {
    /// D4PG settings.
    pub learner: LearnerConfig,
    /// Network shapes.
    pub network: NetworkConfig,
    /// Sharing mode (tables are `shared` or `agent-<k>`).
    pub sharing: Sharing,
    /// Learning agents.
    pub agents: usize,
    /// Seed of the networks.
    pub seed: u64,
    /// Publish parameters every this many steps.
    pub publish_every_steps: u64,
    /// Sampled batches kept ready per table.
    pub prefetch: usize,
    /// Prioritized replay: send priorities back.
    pub prioritized: bool,
    /// Where `learner.safetensors` is written.
    pub checkpoint_dir: Option<PathBuf>,
    /// Seconds between checkpoints (and one at shutdown).
    pub checkpoint_every_s: f64,
    /// Continue from the checkpoint in `checkpoint_dir`.
    pub resume: bool,
    /// Stop at the first passing evaluation round.
    pub stop_on_convergence: bool,
    /// Stop when the policy discriminates.
    pub stop_on_discrimination: bool,
    /// Stop when the policy qualifies (converged, discriminates, passes the driving test); takes
    /// precedence over the two above.
    pub stop_on_qualification: bool,
    /// Wall-clock limit.
    pub max_duration: Option<Duration>,
    /// The run folder (metrics.csv, summary.json, policy.safetensors; config.toml from `config_toml`).
    pub run_dir: Option<PathBuf>,
    /// The run's resolved configuration, written as `config.toml`.
    pub config_toml: Option<String>,
    /// What the policy is trained on (saved with its weights).
    pub training: TrainingInfo,
    /// Token and TLS of its server.
    pub server: ServerOptions,
    /// What convergence means (the evaluator's bar and seeds): the learner judges rounds itself.
    pub criteria: crate::reports::Criteria,
}

/// Handles to a running learner role.
#[derive(Debug, Clone)]
pub struct LearnerHandle {
    /// Its shared state (steps, versions, summary).
    pub shared: Arc<LearnerShared>,
    /// Counters of its policy service.
    pub policy: Arc<crate::policy_service::PolicyStats>,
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
        let (l, v) = checkpoint::load(&path, cfg.learner.clone(), cfg.network.clone(), cfg.sharing, cfg.agents)?;
        tracing::info!(path = %path.display(), step = l.steps(), version = v, "resumed from checkpoint");
        return Ok((l, v));
    }
    Ok((Learner::new(cfg.learner.clone(), cfg.network.clone(), cfg.sharing, cfg.agents, cfg.seed)?, 0))
}

fn versioned(learner: &Learner, version: u64, training: &TrainingInfo) -> Result<PolicySet> {
    let mut set = learner.policy_set()?;
    set.version = version;
    set.training = Some(training.clone());
    Ok(set)
}

/// Runs the learner role: serves on `incoming` until it stops (convergence, discrimination or time
/// limit as configured, or `shutdown`), then writes its final checkpoint and run folder. `started`
/// receives the handle as soon as the services are up.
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
    let summary = Summary::new(cfg.agents, cfg.sharing, cfg.seed);
    let shared = LearnerShared::new(initial, summary, replay.clone(), eval_tx)?;
    shared.set_criteria(cfg.criteria.clone());
    let policy_service = PolicyService::new(shared.policy());
    if let Some(tx) = started {
        let _ = tx.send(LearnerHandle { shared: shared.clone(), policy: policy_service.stats() });
    }

    // Services.
    let (health, health_service) = health_reporter();
    health.set_serving::<LearnerServer<LearnerService>>().await;
    health.set_serving::<PolicyServer<PolicyService>>().await;
    let reflection = reflection(&["genepi.v1.Learner", "genepi.v1.Policy"])
        .map_err(|e| Error::Config { field: "reflection".into(), problem: e.to_string() })?;
    let router = cfg
        .server
        .builder()
        .map_err(|e| Error::Config { field: "tls".into(), problem: e })?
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
    let server = tokio::spawn(serve_router(router, incoming.into(), async move {
        let _ = stop.wait_for(|s| *s).await;
    }));

    // Run folder.
    let mut metrics = match &cfg.run_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
            if let Some(t) = &cfg.config_toml {
                std::fs::write(dir.join("config.toml"), t).map_err(|e| io_err(dir, e))?;
            }
            let file = dir.join("metrics.csv");
            // A resumed learner continues its run's rows.
            let m = if cfg.resume { MetricsWriter::append(&file) } else { MetricsWriter::create(&file) };
            Some(m.map_err(|e| io_err(&file, e))?)
        }
        None => None,
    };

    // Samplers, one per table; the learner thread reads them.
    let samplers: Vec<_> = (0..shared_policies(&cfg))
        .map(|k| replay.sampler(&cfg.sharing.table_name(k), cfg.learner.batch_size, cfg.prefetch))
        .collect();
    let aborts: Vec<_> = samplers.iter().flat_map(|s| s.abort_handles()).collect();
    let (prio_tx, mut prio_rx) = tokio::sync::mpsc::unbounded_channel::<(usize, String, Vec<u64>, Vec<f64>)>();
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
            .map_err(|e| Error::Config { field: "learner thread".into(), problem: e.to_string() })?
    };

    // Decide when to stop; write metrics rows.
    let start = Instant::now();
    tokio::pin!(shutdown);
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    let mut stop_rx = shared.stop_signal();
    let stopped_by = loop {
        tokio::select! {
            _ = &mut shutdown => break "shutdown",
            _ = stop_rx.changed() => break "error",
            ev = eval_rx.recv() => {
                let Some(mut ev) = ev else { break "error" };
                let summary = shared.summary();
                if let Some(dir) = &cfg.run_dir
                    && !ev.milestone_policy.is_empty()
                {
                    // Only the three milestone names make file names (a report is client input).
                    for m in ev.milestones.iter().filter(|m| MILESTONES.contains(&m.as_str())) {
                        let path = dir.join(format!("policy-{m}.safetensors"));
                        std::fs::write(&path, &ev.milestone_policy).map_err(|e| io_err(&path, e))?;
                        tracing::info!(milestone = %m, version = ev.policy_version, path = %path.display(), "milestone policy kept");
                    }
                }
                ev.milestone_policy = Vec::new();
                if let Some(m) = metrics.as_mut() {
                    let row = metrics_row(&shared, &replay, Some(ev)).await;
                    m.row(&row).map_err(|e| io_err(&PathBuf::from("metrics.csv"), e))?;
                    m.flush().map_err(|e| io_err(&PathBuf::from("metrics.csv"), e))?;
                }
                if let Some(milestone) = stop_milestone(&cfg)
                    && summary.reached(milestone)
                {
                    break milestone;
                }
            }
            _ = tick.tick() => {
                // Every second, whether or not an evaluation came: flushed, so that a killed learner
                // leaves its rows.
                if let Some(m) = metrics.as_mut() {
                    let row = metrics_row(&shared, &replay, None).await;
                    m.row(&row).map_err(|e| io_err(&PathBuf::from("metrics.csv"), e))?;
                    m.flush().map_err(|e| io_err(&PathBuf::from("metrics.csv"), e))?;
                }
                if cfg.max_duration.is_some_and(|d| start.elapsed() >= d) {
                    break "time_limit";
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
        .map_err(|e| Error::Config { field: "learner thread".into(), problem: e.to_string() })?
        .map_err(|_| Error::Config { field: "learner thread".into(), problem: "panicked".into() })?;
    prio_task.abort();
    let _ = tokio::time::timeout(Duration::from_secs(10), server).await;
    let stopped_by = if thread_result.is_err() { "error" } else { stopped_by };
    let mut summary = shared.summary();
    summary.finish(
        stopped_by,
        shared.elapsed_s(),
        shared.steps.load(Ordering::Relaxed),
        shared.decisions.load(Ordering::Relaxed),
    );
    summary.learner_sample_wait_s = Some(shared.sample_wait_us.load(Ordering::Relaxed) as f64 / 1e6);
    summary.learner_threads = Some(cfg.learner.threads());
    if let Some(dir) = &cfg.run_dir {
        if let Some(m) = metrics.as_mut() {
            let row = metrics_row(&shared, &replay, None).await;
            m.row(&row).map_err(|e| io_err(dir, e))?;
            m.flush().map_err(|e| io_err(dir, e))?;
        }
        // policy.safetensors is the policy the run is for: the exact version that passed the milestone it
        // stopped at, else the final one (also kept as policy-final.safetensors).
        let kept = dir.join(format!("policy-{stopped_by}.safetensors"));
        if let Some(set) = &final_set {
            let bytes = set.to_bytes()?;
            std::fs::write(dir.join("policy-final.safetensors"), &bytes).map_err(|e| io_err(dir, e))?;
            if !kept.is_file() {
                std::fs::write(dir.join("policy.safetensors"), &bytes).map_err(|e| io_err(dir, e))?;
            }
        }
        if kept.is_file() {
            std::fs::copy(&kept, dir.join("policy.safetensors")).map_err(|e| io_err(&kept, e))?;
        }
        summary.write(&dir.join("summary.json")).map_err(|e| io_err(dir, e))?;
    }
    thread_result?;
    Ok(summary)
}

/// The milestones a run folder keeps a policy for.
pub const MILESTONES: [&str; 3] = ["converged", "discriminated", "qualified"];

/// The milestone whose first passing round ends the run, if any.
fn stop_milestone(cfg: &LearnerRoleConfig) -> Option<&'static str> {
    if cfg.stop_on_qualification {
        Some("qualified")
    } else if cfg.stop_on_discrimination {
        Some("discriminated")
    } else if cfg.stop_on_convergence {
        Some("converged")
    } else {
        None
    }
}

fn shared_policies(cfg: &LearnerRoleConfig) -> usize {
    cfg.sharing.policies(cfg.agents)
}

fn io_err(path: &std::path::Path, e: std::io::Error) -> Error {
    Error::Config { field: path.display().to_string(), problem: e.to_string() }
}

async fn metrics_row(shared: &LearnerShared, replay: &ShardedClient, eval: Option<pb::EvaluationReport>) -> MetricsRow {
    let l = shared.take_losses();
    let avg = |x: f64| (l.n > 0).then(|| (x / l.n as f64) as f32);
    let replay_size =
        replay.info().await.into_iter().filter_map(|(_, r)| r.ok()).flat_map(|i| i.tables).map(|t| t.size).sum();
    MetricsRow {
        wall_time_s: shared.elapsed_s(),
        learner_step: shared.steps.load(Ordering::Relaxed),
        decisions: shared.decisions.load(Ordering::Relaxed),
        replay_size,
        critic_loss: avg(l.critic),
        actor_loss: avg(l.actor),
        q_mean: avg(l.q),
        eval,
    }
}

/// The learner thread: batches from the samplers, one step each, parameters published every K steps,
/// checkpoints every few minutes and at the end. Returns the final policy set.
fn learner_thread(
    mut learner: Learner,
    mut version: u64,
    mut samplers: Vec<genepi_replay::ShardedSampler>,
    shared: Arc<LearnerShared>,
    cfg: LearnerRoleConfig,
    prio_tx: tokio::sync::mpsc::UnboundedSender<(usize, String, Vec<u64>, Vec<f64>)>,
) -> (Option<PolicySet>, Result<()>) {
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(cfg.learner.threads()).build() {
        Ok(p) => p,
        Err(e) => return (None, Err(Error::Config { field: "learner.threads".into(), problem: e.to_string() })),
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
                    shared.sample_wait_us.fetch_add(waiting.elapsed().as_micros() as u64, Ordering::Relaxed);
                    continue;
                }
                found
            };
            shared.sample_wait_us.fetch_add(waiting.elapsed().as_micros() as u64, Ordering::Relaxed);
            let Some((shard, batch)) = got else { break };
            let k = learner.next_policy();
            let weights = cfg.prioritized.then_some(batch.weights.as_slice());
            let m = learner.step(k, &batch.transitions, weights)?;
            if cfg.prioritized {
                let prio = m.sample_loss.iter().map(|&l| l.max(1e-6) as f64).collect();
                let _ = prio_tx.send((shard, cfg.sharing.table_name(k), batch.keys.clone(), prio));
            }
            shared.add_losses(m.critic_loss, m.actor_loss, m.q_mean);
            let steps = learner.steps();
            shared.steps.store(steps, Ordering::Relaxed);
            if steps.is_multiple_of(cfg.publish_every_steps) {
                version += 1;
                shared.publish(versioned(&learner, version, &cfg.training)?)?;
            }
            if let Some(dir) = &cfg.checkpoint_dir
                && last_checkpoint.elapsed() >= checkpoint_every
            {
                checkpoint::save(&learner, cfg.agents, version, &checkpoint::path_in(dir))?;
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
        match checkpoint::save(&learner, cfg.agents, version, &checkpoint::path_in(dir)) {
            Ok(()) => tracing::info!(step = learner.steps(), version, "final learner checkpoint written"),
            Err(e) => tracing::error!(error = %e, "final learner checkpoint failed"),
        }
    }
    (versioned(&learner, version, &cfg.training).ok(), result)
}

#[cfg(test)]
mod tests {
    use super::*;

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
            training: TrainingInfo {
                scenario: "default".into(),
                speed_limit: 36.11,
                max_acceleration: 5.0,
                decision_interval_s: 0.5,
            },
            server: Default::default(),
            criteria: Default::default(),
        }
    }

    #[test]
    fn qualification_takes_precedence_over_discrimination_and_convergence() {
        let mut c = config();
        assert_eq!(stop_milestone(&c), Some("qualified"));
        c.stop_on_qualification = false;
        assert_eq!(stop_milestone(&c), Some("discriminated"));
        c.stop_on_discrimination = false;
        assert_eq!(stop_milestone(&c), Some("converged"));
        c.stop_on_convergence = false;
        assert_eq!(stop_milestone(&c), None);
    }
}
