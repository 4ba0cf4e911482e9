//! `genepi train`: every role of the system in one process — replay shards, the learner (with its
//! `Learner` and `Policy` services), the actors and the evaluator — joined by in-process gRPC
//! channels. The bytes on those channels are the same HTTP/2 and protobuf as between processes, so the
//! embedded default and distributed runs (`genepi launch`, containers) share one code path.
//!
//! [`lockstep`] is the deterministic alternative for tests and reproducible experiments: the same
//! actor, table and learner types taking turns on one thread.

use crate::config::Config;
use crate::roles;
use anyhow::{Context, Result, anyhow};
use genepi_actor::Actor;
use genepi_actor::role::{run_actor, run_evaluator};
use genepi_learner::Learner;
use genepi_learner::role;
use genepi_learner::run::Summary;
use genepi_policy::PolicySet;
use genepi_proto::access::Peer;
use genepi_proto::grpc::in_process;
use genepi_proto::pb;
use genepi_replay::{ClientConfig, SampledBatch, ShardedClient, Table, TableSet, serve};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// Live figures for progress displays.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    /// Seconds since the learner started.
    pub elapsed_s: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Agent decisions reported by the actors.
    pub decisions: u64,
    /// Items over every replay table.
    pub replay_size: usize,
    /// Latest evaluation round.
    pub latest: Option<pb::EvaluationReport>,
    /// The furthest milestone reached: `training`, `converged`, `discriminated` or `qualified`.
    pub milestone: &'static str,
}

/// The furthest milestone `s` has reached.
pub fn milestone(s: &Summary) -> &'static str {
    ["qualified", "discriminated", "converged"].into_iter().find(|m| s.reached(m)).unwrap_or("training")
}

/// Trains as `cfg` says and writes the run folder `out` (config.toml, metrics.csv,
/// policy.safetensors, summary.json). `on_progress` is called about five times a second.
pub fn train(cfg: &Config, out: &Path, on_progress: impl FnMut(&Progress)) -> Result<Summary> {
    train_with_metrics(cfg, out, None, on_progress)
}

/// [`train`], serving every role's Prometheus metrics on `metrics` when given.
pub fn train_with_metrics(
    cfg: &Config,
    out: &Path,
    metrics: Option<std::net::SocketAddr>,
    on_progress: impl FnMut(&Progress),
) -> Result<Summary> {
    cfg.validate_training()?;
    let rt =
        tokio::runtime::Builder::new_multi_thread().worker_threads(2).thread_name("genepi-io").enable_all().build()?;
    rt.block_on(async {
        let args = crate::metrics::MetricsArgs { metrics_listen: metrics };
        let registry = args.start().await?;
        train_services(cfg, out, &registry, on_progress).await
    })
}

async fn train_services(
    cfg: &Config,
    out: &Path,
    registry: &crate::metrics::Registry,
    mut on_progress: impl FnMut(&Progress),
) -> Result<Summary> {
    use crate::metrics::roles as sources;
    std::fs::create_dir_all(out).with_context(|| format!("creating run folder {}", out.display()))?;
    let shards = cfg.run.shards;
    let mut shard_stops = Vec::new();
    let mut shard_tasks = Vec::new();
    let mut channels = Vec::new();
    let mut table_sets = Vec::new();
    for s in 0..shards {
        let rc = roles::replay_server_config(cfg, shards, None);
        let tables = Arc::new(TableSet::open(&rc)?);
        sources::replay(registry, &format!("replay-{s}"), tables.clone());
        let (incoming, connector) = in_process();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let t = tables.clone();
        shard_tasks.push(tokio::spawn(async move {
            serve(&rc, t, &Default::default(), incoming, async {
                let _ = rx.await;
            })
            .await
        }));
        shard_stops.push(tx);
        channels.push((format!("in-process-replay-{s}"), connector.channel()));
        table_sets.push(tables);
    }
    let replay = ShardedClient::from_channels(channels, ClientConfig::default());

    let (incoming, learner_conn) = in_process();
    let (handle_tx, handle_rx) = tokio::sync::oneshot::channel();
    let lcfg = roles::learner_role_config(cfg, Some(out.to_path_buf()), None, false);
    let mut learner_task =
        tokio::spawn(role::run(lcfg, replay.clone(), incoming, std::future::pending::<()>(), Some(handle_tx)));
    let handle = handle_rx.await.map_err(|_| anyhow!("the learner failed to start"))?;
    sources::learner(registry, handle.shared.clone());
    sources::policy(registry, handle.policy.clone());

    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let stopped = |mut rx: tokio::sync::watch::Receiver<bool>| async move {
        let _ = rx.wait_for(|s| *s).await;
    };
    let mut workers = Vec::new();
    for k in 0..cfg.run.actors {
        let a = roles::actor_role_config(cfg, k, cfg.run.actors);
        sources::actor(registry, &a.id, a.stats.clone());
        let (ch, rp, st) = (Peer::open(learner_conn.channel()), replay.clone(), stopped(stop_rx.clone()));
        workers.push(tokio::spawn(async move { run_actor(a, ch, rp, st).await.map(|_| ()) }));
    }
    let e = roles::evaluator_role_config(cfg)?;
    sources::evaluator(registry, e.stats.clone());
    let (ch, st) = (Peer::open(learner_conn.channel()), stopped(stop_rx.clone()));
    workers.push(tokio::spawn(async move { run_evaluator(e, ch, st).await }));

    let shared = handle.shared.clone();
    let summary = loop {
        tokio::select! {
            r = &mut learner_task => break r.map_err(|e| anyhow!("the learner task failed: {e}"))??,
            _ = tokio::time::sleep(Duration::from_millis(200)) => {
                on_progress(&Progress {
                    elapsed_s: shared.elapsed_s(),
                    learner_steps: shared.steps.load(Ordering::Relaxed),
                    decisions: shared.decisions.load(Ordering::Relaxed),
                    replay_size: table_sets.iter().flat_map(|t| t.iter().map(|x| x.size())).sum(),
                    latest: shared.latest_evaluation(),
                    milestone: milestone(&shared.summary()),
                });
            }
        }
    };
    let _ = stop_tx.send(true);
    for w in workers {
        match tokio::time::timeout(Duration::from_secs(10), w).await {
            Ok(Ok(Err(e))) => tracing::warn!(error = %e, "a role ended with an error"),
            Ok(Err(e)) => tracing::warn!(error = %e, "a role task failed"),
            Err(_) => tracing::warn!("a role did not stop within 10 s"),
            Ok(Ok(Ok(()))) => {}
        }
    }
    for tx in shard_stops {
        let _ = tx.send(());
    }
    for t in shard_tasks {
        let _ = tokio::time::timeout(Duration::from_secs(10), t).await;
    }
    Ok(summary)
}

/// Observation and action floats of the road.
fn cfg_dims() -> (usize, usize) {
    (genepi_sim::OBS_DIM, 1)
}

/// Trains for `steps` learner steps with the actor and the learner taking turns on the calling thread:
/// bit-for-bit reproducible from the seed (the threaded [`train`] is not, since its interleaving
/// depends on timing). The rate limiter still sets how many transitions each step waits for. Returns
/// the final policy set.
pub fn lockstep(cfg: &Config, steps: u64) -> Result<PolicySet> {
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
    let (od, ad) = cfg_dims();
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
    }
    let mut set = learner.policy_set()?;
    set.version = version;
    set.training = Some(cfg.training_info());
    Ok(set)
}
