//! The distributed actor–learner with every service in-process: a small run that learns, an actor
//! dropped and replaced, a shard stopped mid-run, a learner stopped and resumed, and a slow parameter
//! subscriber.

use genepi::config::Config;
use genepi::roles;
use genepi_actor::role::{ActorStats, run_actor, run_evaluator};
use genepi_learner::role::{LearnerHandle, LearnerRoleConfig};
use genepi_learner::run::Summary;
use genepi_proto::access::Peer;
use genepi_proto::grpc::{InProcessConnector, Incoming, in_process};
use genepi_proto::pb;
use genepi_proto::pb::learner_client::LearnerClient;
use genepi_replay::{ClientConfig, ShardedClient, TableSet, serve};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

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

struct Shard {
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<genepi_replay::Result<()>>,
    tables: Arc<TableSet>,
}

fn start_shard(cfg: &Config, shards: usize) -> (Shard, InProcessConnector) {
    let rc = roles::replay_server_config(cfg, shards, None);
    let tables = Arc::new(TableSet::open(&rc).unwrap());
    let (incoming, conn) = in_process();
    let (tx, rx) = oneshot::channel::<()>();
    let t = tables.clone();
    let task = tokio::spawn(async move {
        serve(&rc, t, &Default::default(), incoming, async {
            let _ = rx.await;
        })
        .await
    });
    (Shard { stop: Some(tx), task, tables }, conn)
}

impl Shard {
    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(10), self.task).await.unwrap().unwrap().unwrap();
    }
}

fn client(conns: &[&InProcessConnector]) -> ShardedClient {
    let cfg = ClientConfig {
        backoff_min: Duration::from_millis(20),
        backoff_max: Duration::from_millis(200),
        ..Default::default()
    };
    ShardedClient::from_channels(
        conns.iter().enumerate().map(|(i, c)| (format!("shard-{i}"), c.channel())).collect(),
        cfg,
    )
}

struct Learner {
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<genepi_learner::Result<Summary>>,
    handle: LearnerHandle,
}

async fn start_learner(
    lcfg: LearnerRoleConfig,
    replay: ShardedClient,
    incoming: impl Into<Incoming> + Send + 'static,
) -> Learner {
    let (stop_tx, stop_rx) = oneshot::channel::<()>();
    let (htx, hrx) = oneshot::channel();
    let task = tokio::spawn(async move {
        genepi_learner::role::run(
            lcfg,
            replay,
            incoming,
            async {
                let _ = stop_rx.await;
            },
            Some(htx),
        )
        .await
    });
    Learner { stop: Some(stop_tx), task, handle: hrx.await.unwrap() }
}

impl Learner {
    fn steps(&self) -> u64 {
        self.handle.shared.steps.load(Ordering::Relaxed)
    }

    async fn wait_steps(&self, n: u64, within: Duration) {
        let deadline = tokio::time::Instant::now() + within;
        while self.steps() < n {
            assert!(tokio::time::Instant::now() < deadline, "learner stuck at {} steps, waiting for {n}", self.steps());
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn stop(mut self) -> Summary {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(20), self.task).await.unwrap().unwrap().unwrap()
    }
}

struct Worker {
    stop: oneshot::Sender<()>,
    task: JoinHandle<Arc<ActorStats>>,
}

fn start_actor(cfg: &Config, k: usize, actors: usize, learner: &InProcessConnector, replay: ShardedClient) -> Worker {
    let a = roles::actor_role_config(cfg, k, actors);
    let (tx, rx) = oneshot::channel::<()>();
    let ch = Peer::open(learner.channel());
    let task = tokio::spawn(async move {
        run_actor(a, ch, replay, async {
            let _ = rx.await;
        })
        .await
        .unwrap()
    });
    Worker { stop: tx, task }
}

impl Worker {
    async fn stop(self) -> Arc<ActorStats> {
        let _ = self.stop.send(());
        tokio::time::timeout(Duration::from_secs(10), self.task).await.unwrap().unwrap()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_small_distributed_run_learns() {
    let mut cfg = config();
    cfg.run.max_minutes = 3.0;
    let (a, ca) = start_shard(&cfg, 2);
    let (b, cb) = start_shard(&cfg, 2);
    let replay = client(&[&ca, &cb]);
    let (incoming, lconn) = in_process();
    let dir = tempfile::tempdir().unwrap();
    let lcfg = roles::learner_role_config(&cfg, Some(dir.path().to_path_buf()), None, false);
    let learner = start_learner(lcfg, replay.clone(), incoming).await;
    let actors: Vec<Worker> = (0..2).map(|k| start_actor(&cfg, k, 2, &lconn, replay.clone())).collect();
    let e = roles::evaluator_role_config(&cfg).unwrap();
    let (etx, erx) = oneshot::channel::<()>();
    let ech = Peer::open(lconn.channel());
    let evaluator = tokio::spawn(async move {
        run_evaluator(e, ech, async {
            let _ = erx.await;
        })
        .await
    });
    // The learner stops by itself at convergence.
    let summary = tokio::time::timeout(Duration::from_secs(240), learner.task).await.unwrap().unwrap().unwrap();
    let _ = etx.send(());
    evaluator.await.unwrap().unwrap();
    for w in actors {
        let stats = w.stop().await;
        assert!(stats.transitions_sent.load(Ordering::Relaxed) > 1000);
    }
    assert!(summary.converged, "{summary:?}");
    assert_eq!(summary.stopped_by, "converged");
    // The first round evaluated the untrained policy; the last one is clearly better.
    let metrics = std::fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    let scores: Vec<f32> =
        metrics.lines().skip(1).filter_map(|l| l.split(',').nth(9).and_then(|s| s.parse().ok())).collect();
    assert!(scores.len() >= 2, "{metrics}");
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
    assert_eq!(Some(&kept.version), summary.milestone_versions.get("converged"));
    assert!(dir.path().join("policy-final.safetensors").exists());
    // Both shards took inserts.
    assert!(a.tables.iter().all(|t| t.info().inserted > 0) && b.tables.iter().all(|t| t.info().inserted > 0));
    a.stop().await;
    b.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_actor_dropped_mid_stream_is_replaced() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let (shard, conn) = start_shard(&cfg, 1);
    let replay = client(&[&conn]);
    let (incoming, lconn) = in_process();
    let learner = start_learner(roles::learner_role_config(&cfg, None, None, false), replay.clone(), incoming).await;
    let first = start_actor(&cfg, 0, 1, &lconn, replay.clone());
    learner.wait_steps(100, Duration::from_secs(60)).await;
    let stats = first.stop().await;
    assert!(stats.decisions.load(Ordering::Relaxed) > 0);
    // With no actor, the rate limiter soon holds the learner; it is still alive and serving.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let before = learner.steps();
    let mut c = LearnerClient::new(lconn.channel());
    let status = c.status(pb::StatusRequest {}).await.unwrap().into_inner();
    assert!(status.learner_step >= 100 && status.policy_version > 0);
    // A new actor joins and training goes on.
    let second = start_actor(&cfg, 0, 1, &lconn, replay.clone());
    learner.wait_steps(before + 100, Duration::from_secs(60)).await;
    let stats = second.stop().await;
    assert!(stats.policy_version.load(Ordering::Relaxed) > 0, "the new actor follows the current parameters");
    learner.stop().await;
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stopped_shard_leaves_the_other_serving() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let (a, ca) = start_shard(&cfg, 2);
    let (b, cb) = start_shard(&cfg, 2);
    let replay = client(&[&ca, &cb]);
    let (incoming, lconn) = in_process();
    let learner = start_learner(roles::learner_role_config(&cfg, None, None, false), replay.clone(), incoming).await;
    let actor = start_actor(&cfg, 0, 1, &lconn, replay.clone());
    learner.wait_steps(100, Duration::from_secs(60)).await;
    b.stop().await;
    let inserted = a.tables.iter().map(|t| t.info().inserted).sum::<u64>();
    let steps = learner.steps();
    // The learner keeps training on shard a; the actor's inserts re-route there.
    learner.wait_steps(steps + 150, Duration::from_secs(60)).await;
    assert!(a.tables.iter().map(|t| t.info().inserted).sum::<u64>() > inserted + 500);
    actor.stop().await;
    learner.stop().await;
    a.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resumed_learner_continues_at_the_same_step_and_version() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let ckpt = tempfile::tempdir().unwrap();
    let (shard, conn) = start_shard(&cfg, 1);
    let replay = client(&[&conn]);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let url = format!("http://{addr}");
    let lcfg = roles::learner_role_config(&cfg, None, Some(ckpt.path().to_path_buf()), false);
    let learner = start_learner(lcfg, replay.clone(), listener).await;
    // The actor reaches the learner over TCP, so that it can find the restarted one at the same address.
    let a = roles::actor_role_config(&cfg, 0, 1);
    let (atx, arx) = oneshot::channel::<()>();
    let channel = Peer::open(tonic::transport::Endpoint::from_shared(url.clone()).unwrap().connect_lazy());
    let actor = tokio::spawn(async move {
        run_actor(a, channel, replay_clone(&conn), async {
            let _ = arx.await;
        })
        .await
        .unwrap()
    });
    learner.wait_steps(150, Duration::from_secs(60)).await;
    let before = learner.stop().await;
    let (steps, version) = (before.learner_steps, learner_version(ckpt.path()));
    assert!(steps >= 150);
    // Restart on the same address from the checkpoint.
    let listener = bind_retry(addr).await;
    let lcfg = roles::learner_role_config(&cfg, None, Some(ckpt.path().to_path_buf()), true);
    let learner = start_learner(lcfg, replay.clone(), listener).await;
    assert_eq!(learner.steps(), steps, "the same learner step");
    assert_eq!(learner.handle.shared.version.load(Ordering::Relaxed), version, "the same policy version");
    // The actor picks up the new stream: it keeps feeding replay and the learner moves on.
    learner.wait_steps(steps + 100, Duration::from_secs(60)).await;
    let _ = atx.send(());
    let stats = tokio::time::timeout(Duration::from_secs(10), actor).await.unwrap().unwrap();
    assert!(stats.policy_version.load(Ordering::Relaxed) > version, "the actor follows the resumed learner's versions");
    learner.stop().await;
    shard.stop().await;
}

fn replay_clone(conn: &InProcessConnector) -> ShardedClient {
    client(&[conn])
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

async fn bind_retry(addr: std::net::SocketAddr) -> tokio::net::TcpListener {
    for _ in 0..100 {
        if let Ok(l) = tokio::net::TcpListener::bind(addr).await {
            return l;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("could not rebind {addr}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_slow_subscriber_gets_the_newest_version_not_a_backlog() {
    let cfg = config();
    let set =
        genepi_policy::PolicySet::init(&cfg.network, genepi_policy::Sharing::Shared, 6, 1, &candle_core::Device::Cpu)
            .unwrap();
    let (tx, _rx) = tokio::sync::mpsc::unbounded_channel();
    let (shard, conn) = start_shard(&cfg, 1);
    let shared =
        genepi_learner::service::LearnerShared::new(set.clone(), Summary::default(), client(&[&conn]), tx).unwrap();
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
        shared.publish(s).unwrap();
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
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_rows_reach_the_file_every_second_without_an_evaluator() {
    let mut cfg = config();
    cfg.run.stop_on_convergence = false;
    let run = tempfile::tempdir().unwrap();
    let (shard, conn) = start_shard(&cfg, 1);
    let (incoming, _lconn) = in_process();
    let lcfg = roles::learner_role_config(&cfg, Some(run.path().to_path_buf()), None, false);
    let learner = start_learner(lcfg, client(&[&conn]), incoming).await;
    // No evaluator, no actor: the once-a-second rows must still be on disk while the learner runs (a
    // killed learner keeps them).
    tokio::time::sleep(Duration::from_millis(3500)).await;
    let text = std::fs::read_to_string(run.path().join("metrics.csv")).unwrap();
    let rows = text.lines().count().saturating_sub(1);
    assert!(rows >= 2, "{rows} rows after 3.5 s:\n{text}");
    learner.stop().await;
    shard.stop().await;
}
