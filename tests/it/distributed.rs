//! The distributed actor–learner with every service in-process: a small run that learns, an actor
//! dropped and replaced, a shard stopped mid-run, a learner stopped and resumed, a subscriber of a
//! learner resumed at an earlier version, and a slow parameter subscriber; the accounting of every
//! transition of actor lives that stopped.

use crate::common::bind_retry;
use genepi_learner::summary::Summary;
use genepi_proto::grpc::in_process;
use genepi_proto::pb;
use genepi_proto::pb::learner_client::LearnerClient;
use genepi_replay::{ClientConfig, ShardedClient};
use genepi_run::config::Config;
use genepi_run::embedded::{LocalLearner, LocalShard, start_actor, start_evaluator};
use genepi_run::plan::plan;
use std::sync::atomic::Ordering;
use std::time::Duration;

/// 6 agents on a 1 km road: learns within a CI budget.
fn config() -> Config {
    let mut cfg = Config::default();
    cfg.run.agents = 6;
    cfg.run.seed = 3;
    cfg.road.length_m = 1000.0;
    cfg.eval.every_s = 2.0;
    // These runs stop at convergence (or not at all); qualification has its own test.
    cfg.run.stop_on_qualification = false;
    cfg
}

/// One shard of `shards`, as the run's plan configures it.
fn start_shard(cfg: &Config, shards: usize) -> LocalShard {
    let mut cfg = cfg.clone();
    cfg.run.shards = shards;
    LocalShard::start(plan(&cfg).unwrap().shards.remove(0)).unwrap()
}

fn client(shards: &[&LocalShard]) -> ShardedClient {
    let cfg = ClientConfig {
        backoff_min: Duration::from_millis(20),
        backoff_max: Duration::from_millis(200),
        ..Default::default()
    };
    ShardedClient::from_channels(
        shards.iter().enumerate().map(|(i, s)| (format!("shard-{i}"), s.channel())).collect(),
        cfg,
    )
}

async fn wait_steps(learner: &LocalLearner, n: u64, within: Duration) {
    let deadline = tokio::time::Instant::now() + within;
    while learner.steps() < n {
        assert!(tokio::time::Instant::now() < deadline, "learner stuck at {} steps, waiting for {n}", learner.steps());
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Actor `k` of `actors` of the run's plan.
fn actor(cfg: &Config, k: usize, actors: usize) -> genepi_actor::role::ActorRoleConfig {
    let mut cfg = cfg.clone();
    cfg.run.actors = actors;
    plan(&cfg).unwrap().actors.remove(k)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_distributed_run_learns() {
    let mut cfg = config();
    cfg.run.max_minutes = 3.0;
    let (a, b) = (start_shard(&cfg, 2), start_shard(&cfg, 2));
    let replay = client(&[&a, &b]);
    let dir = tempfile::tempdir().unwrap();
    let lcfg = plan(&cfg).unwrap().with_run_dir(dir.path()).learner;
    let mut learner = LocalLearner::start(lcfg, replay.clone()).await.unwrap();
    let actors: Vec<_> = (0..2).map(|k| start_actor(actor(&cfg, k, 2), learner.peer(), replay.clone())).collect();
    let evaluator = start_evaluator(plan(&cfg).unwrap().evaluator, learner.peer());
    // The learner stops by itself at convergence.
    let summary = tokio::time::timeout(Duration::from_secs(240), learner.finished()).await.unwrap().unwrap();
    evaluator.stop().await.unwrap();
    for w in actors {
        let stats = w.stop().await.unwrap();
        assert!(stats.transitions_sent.load(Ordering::Relaxed) > 1000);
    }
    assert!(summary.converged, "{summary:?}");
    assert_eq!(
        summary.stopped_by,
        Some(genepi_learner::summary::StopReason::Reached(genepi_proto::Milestone::Converged))
    );
    // The first round evaluated the untrained policy; the last one is clearly better.
    let metrics = genepi_learner::metrics_csv::MetricsTable::read(&dir.path().join("metrics.csv")).unwrap();
    let scores: Vec<f32> = metrics.column("eval/mean_score").unwrap().into_iter().flatten().collect();
    assert!(scores.len() >= 2, "{metrics:?}");
    assert!(
        scores[scores.len() - 1] > scores[0] + 0.1,
        "untrained {} → trained {}",
        scores[0],
        scores[scores.len() - 1]
    );
    assert!(dir.path().join("policy.safetensors").exists() && dir.path().join("summary.json").exists());
    // The run folder keeps the exact version that converged, and policy.safetensors is that one.
    let converged = std::fs::read(dir.path().join("policy-converged.safetensors")).unwrap();
    assert_eq!(converged, std::fs::read(dir.path().join("policy.safetensors")).unwrap());
    let kept = genepi_policy::PolicySet::from_bytes(&converged, &candle_core::Device::Cpu).unwrap();
    assert_eq!(Some(&kept.version), summary.milestone_versions.get(&genepi_proto::Milestone::Converged));
    assert!(dir.path().join("policy-final.safetensors").exists());
    // Both shards took inserts.
    assert!(a.tables.iter().all(|t| t.info().inserted > 0) && b.tables.iter().all(|t| t.info().inserted > 0));
    a.stop().await.unwrap();
    b.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_actor_dropped_mid_stream_is_replaced() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let shard = start_shard(&cfg, 1);
    let replay = client(&[&shard]);
    let learner = LocalLearner::start(plan(&cfg).unwrap().learner, replay.clone()).await.unwrap();
    let first = start_actor(actor(&cfg, 0, 1), learner.peer(), replay.clone());
    wait_steps(&learner, 100, Duration::from_secs(60)).await;
    let stats = first.stop().await.unwrap();
    assert!(stats.decisions.load(Ordering::Relaxed) > 0);
    // With no actor, the rate limiter soon holds the learner; it is still alive and serving.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = learner.steps();
    let mut c = LearnerClient::new(learner.peer().auth_channel());
    let status = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert!(status.learner_step >= 100 && status.policy_version > 0);
    // A new actor joins and training goes on.
    let second = start_actor(actor(&cfg, 0, 1), learner.peer(), replay.clone());
    wait_steps(&learner, before + 100, Duration::from_secs(60)).await;
    let stats = second.stop().await.unwrap();
    assert!(stats.policy_version.load(Ordering::Relaxed) > 0, "the new actor follows the current parameters");
    learner.stop().await.unwrap();
    shard.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_shard_leaves_the_other_serving() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let (a, b) = (start_shard(&cfg, 2), start_shard(&cfg, 2));
    let replay = client(&[&a, &b]);
    let learner = LocalLearner::start(plan(&cfg).unwrap().learner, replay.clone()).await.unwrap();
    let actor = start_actor(actor(&cfg, 0, 1), learner.peer(), replay.clone());
    wait_steps(&learner, 100, Duration::from_secs(60)).await;
    b.stop().await.unwrap();
    let inserted = a.tables.iter().map(|t| t.info().inserted).sum::<u64>();
    let steps = learner.steps();
    // The learner keeps training on shard a; the actor's inserts re-route there.
    wait_steps(&learner, steps + 150, Duration::from_secs(60)).await;
    assert!(a.tables.iter().map(|t| t.info().inserted).sum::<u64>() > inserted + 500);
    actor.stop().await.unwrap();
    learner.stop().await.unwrap();
    a.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resumed_learner_continues_at_the_same_step_and_version() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let ckpt = tempfile::tempdir().unwrap();
    let shard = start_shard(&cfg, 1);
    let replay = client(&[&shard]);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let mut lcfg = plan(&cfg).unwrap().learner;
    lcfg.checkpoint_dir = Some(ckpt.path().to_path_buf());
    let learner = LocalLearner::start_tcp(lcfg.clone(), replay.clone(), listener).await.unwrap();
    // The actor reaches the learner over TCP, so that it can find the restarted one at the same address.
    let actor = start_actor(actor(&cfg, 0, 1), learner.peer(), client(&[&shard]));
    wait_steps(&learner, 150, Duration::from_secs(60)).await;
    let before = learner.stop().await.unwrap();
    let (steps, version) = (before.learner_steps, learner_version(ckpt.path()));
    assert!(steps >= 150);
    // Restart on the same address from the checkpoint.
    let listener = bind_retry(addr).await;
    lcfg.resume = true;
    let learner = LocalLearner::start_tcp(lcfg, replay.clone(), listener).await.unwrap();
    assert_eq!(learner.steps(), steps, "the same learner step");
    assert_eq!(learner.handle.shared.params.version(), version, "the same policy version");
    // The actor picks up the new stream: it keeps feeding replay and the learner moves on.
    wait_steps(&learner, steps + 100, Duration::from_secs(60)).await;
    let stats = actor.stop().await.unwrap();
    assert!(stats.policy_version.load(Ordering::Relaxed) > version, "the actor follows the resumed learner's versions");
    learner.stop().await.unwrap();
    shard.stop().await.unwrap();
}

/// The policy version stored in a learner checkpoint.
fn learner_version(dir: &std::path::Path) -> u64 {
    let bytes = std::fs::read(genepi_learner::checkpoint::path_in(dir)).unwrap();
    let (_, meta) = safetensors_meta(&bytes);
    let v: serde_json::Value = serde_json::from_str(&meta).unwrap();
    v["version"].as_u64().unwrap()
}

fn safetensors_meta(bytes: &[u8]) -> (usize, String) {
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    (n, header["__metadata__"]["genepi"].as_str().unwrap().to_owned())
}

/// A learner life serving `set` (and what it publishes after) on `listener` until the returned sender
/// fires: its shared state, the sender, and the server task.
async fn learner_life(
    set: genepi_policy::PolicySet,
    shard: &LocalShard,
    listener: tokio::net::TcpListener,
) -> (
    std::sync::Arc<genepi_learner::service::LearnerShared>,
    tokio::sync::oneshot::Sender<()>,
    tokio::task::JoinHandle<()>,
) {
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    let shared = genepi_learner::service::LearnerShared::new(set, Summary::default(), client(&[shard]), tx).unwrap();
    let svc = pb::learner_server::LearnerServer::new(genepi_learner::service::LearnerService::new(shared.clone()))
        .max_encoding_message_size(64 << 20);
    let router = genepi_proto::access::ServerOptions::default().builder().unwrap().add_service(svc);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(async move {
        let _ = genepi_proto::grpc::serve_router(router, listener.into(), async {
            let _ = stopped.await;
        })
        .await;
    });
    (shared, stop, task)
}

async fn wait_version(slot: &genepi_actor::parameters::ParameterSlot, v: u64) {
    let deadline = tokio::time::Instant::now() + Duration::from_secs(20);
    while slot.version() != v {
        assert!(tokio::time::Instant::now() < deadline, "the subscriber holds version {}, not {v}", slot.version());
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_subscriber_follows_a_learner_resumed_at_an_earlier_version_at_once() {
    // A learner life publishes up to version 40 and dies; the next life resumes from a checkpoint of
    // version 25 with other weights. Subscribers must drive the new life's weights at once, not the dead
    // life's version 40 until the new life happens to pass it.
    let cfg = config();
    let init = |seed| {
        genepi_policy::PolicySet::init(&cfg.network, genepi_policy::Sharing::Shared, 6, seed, &candle_core::Device::Cpu)
            .unwrap()
    };
    let (old, new) = (init(1), init(2));
    let shard = start_shard(&cfg, 1);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (shared, stop, task) = learner_life(old.clone(), &shard, listener).await;
    let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}")).unwrap().connect_lazy();
    let slot = std::sync::Arc::new(genepi_actor::parameters::ParameterSlot::new(old.clone()));
    let (stop_sub, stop_rx) = tokio::sync::watch::channel(false);
    let follower = tokio::spawn(genepi_actor::parameters::follow_parameters(
        genepi_proto::access::Peer::open(channel),
        "subscriber".into(),
        slot.clone(),
        stop_rx,
    ));
    for v in 1..=40 {
        let mut s = old.clone();
        s.version = v;
        shared.params.publish(s).unwrap();
    }
    wait_version(&slot, 40).await;
    shared.request_stop();
    let _ = stop.send(());
    task.await.unwrap();

    let mut resumed = new.clone();
    resumed.version = 25;
    let (shared, stop, task) = learner_life(resumed.clone(), &shard, bind_retry(addr).await).await;
    wait_version(&slot, 25).await;
    assert_eq!(slot.latest().to_bytes().unwrap(), resumed.to_bytes().unwrap(), "the new life's weights");
    // And on from there, version by version.
    let mut next = new.clone();
    next.version = 26;
    shared.params.publish(next).unwrap();
    wait_version(&slot, 26).await;
    let _ = stop_sub.send(true);
    follower.await.unwrap();
    shared.request_stop();
    let _ = stop.send(());
    task.await.unwrap();
    shard.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_subscriber_gets_the_newest_version_not_a_backlog() {
    let cfg = config();
    let set =
        genepi_policy::PolicySet::init(&cfg.network, genepi_policy::Sharing::Shared, 6, 1, &candle_core::Device::Cpu)
            .unwrap();
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    let shard = start_shard(&cfg, 1);
    let shared =
        genepi_learner::service::LearnerShared::new(set.clone(), Summary::default(), client(&[&shard]), tx).unwrap();
    let (incoming, lconn) = in_process();
    let svc = pb::learner_server::LearnerServer::new(genepi_learner::service::LearnerService::new(shared.clone()))
        .max_encoding_message_size(64 << 20);
    let router = genepi_proto::access::ServerOptions::default().builder().unwrap().add_service(svc);
    tokio::spawn(genepi_proto::grpc::serve_router(router, incoming.into(), std::future::pending()));
    let mut c = LearnerClient::new(lconn.channel()).max_decoding_message_size(64 << 20);
    let mut stream =
        c.parameters(pb::ParametersRequest { subscriber: "slow".into(), min_version: 0 }).await.unwrap().into_inner();
    assert_eq!(stream.message().await.unwrap().unwrap().version, 0);
    // 50 versions while the subscriber is busy elsewhere.
    for v in 1..=50 {
        let mut s = set.clone();
        s.version = v;
        shared.params.publish(s).unwrap();
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut got = Vec::new();
    while let Ok(Some(Ok(Some(m)))) = tokio::time::timeout(Duration::from_millis(300), stream.message()).await.map(Some)
    {
        got.push(m.version);
    }
    // Transport buffers may hold a few snapshots already sent, but not the 50 versions.
    assert!(got.len() <= 10, "no backlog: received {got:?}");
    assert_eq!(got.last(), Some(&50), "the newest version: {got:?}");
    shared.request_stop();
    shard.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_rows_reach_the_file_every_second_without_an_evaluator() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let run = tempfile::tempdir().unwrap();
    let shard = start_shard(&cfg, 1);
    let lcfg = plan(&cfg).unwrap().with_run_dir(run.path()).learner;
    let learner = LocalLearner::start(lcfg, client(&[&shard])).await.unwrap();
    // No evaluator, no actor: the once-a-second rows must still be on disk while the learner runs (a
    // killed learner keeps them).
    tokio::time::sleep(Duration::from_millis(3500)).await;
    let text = std::fs::read_to_string(run.path().join("metrics.csv")).unwrap();
    let rows = text.lines().count().saturating_sub(1);
    assert!(rows >= 2, "{rows} rows after 3.5 s:\n{text}");
    learner.stop().await.unwrap();
    shard.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_transition_of_actor_lives_that_stopped_is_held_once_and_the_run_folder_proves_it() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let run = tempfile::tempdir().unwrap();
    let (a, b) = (start_shard(&cfg, 2), start_shard(&cfg, 2));
    let replay = client(&[&a, &b]);
    let lcfg = plan(&cfg).unwrap().with_run_dir(run.path()).learner;
    let learner = LocalLearner::start(lcfg, replay.clone()).await.unwrap();
    // Two lives of actor 0, one after the other, each stopped while the shards keep taking batches.
    let mut generated = 0;
    for _ in 0..2 {
        let life = start_actor(actor(&cfg, 0, 1), learner.peer(), replay.clone());
        let target = learner.steps() + 100;
        wait_steps(&learner, target, Duration::from_secs(60)).await;
        let stats = life.stop().await.unwrap();
        let made = stats.account.generated.load(Ordering::Relaxed);
        assert_eq!(stats.transitions_sent.load(Ordering::Relaxed), made, "a clean stop sends everything it made");
        assert_eq!(stats.transitions_dropped.load(Ordering::Relaxed), 0);
        generated += made;
    }
    // The next metrics row rewrites accounting.json with both final accounts.
    let path = run.path().join(genepi_learner::folder::ACCOUNTING);
    let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
    let ledger = loop {
        if let Ok(l) = genepi_learner::accounting::Ledger::read(&path)
            && l.reconciliation.final_writers == 2
        {
            break l;
        }
        assert!(tokio::time::Instant::now() < deadline, "no ledger with two final accounts in {}", path.display());
        tokio::time::sleep(Duration::from_millis(200)).await;
    };
    let r = &ledger.reconciliation;
    assert_eq!((r.writers, r.unexplained, r.generated), (2, 0, generated), "{r}");
    assert_eq!((r.acknowledged, r.held), (generated, generated), "{r}");
    assert_eq!(r.dropped_outbox + r.dropped_refused + r.dropped_shutdown + r.cut_at_shutdown, 0, "{r}");
    let inserted: u64 = [&a, &b].iter().flat_map(|s| s.tables.iter()).map(|t| t.info().inserted).sum();
    assert_eq!(inserted, generated, "the shards took nothing else, nothing twice");
    assert!(ledger.shards.iter().all(|h| h.reachable && h.crash_restores == 0), "{:?}", ledger.shards);
    learner.stop().await.unwrap();
    a.stop().await.unwrap();
    b.stop().await.unwrap();
}
