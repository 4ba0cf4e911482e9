//! Hostile and careless clients against real loopback servers: each case here once exhausted, corrupted
//! or steered a run (issue "Hardening"), and must now get a clear refusal that changes nothing.

use genepi_learner::service::{LearnerService, LearnerShared};
use genepi_learner::summary::Summary;
use genepi_policy::{PolicySet, Sharing};
use genepi_proto::access::{ClientOptions, Peer, Role, ServerOptions};
use genepi_proto::grpc::serve_router;
use genepi_proto::pb;
use genepi_proto::pb::learner_client::LearnerClient;
use genepi_proto::pb::learner_server::LearnerServer;
use genepi_proto::pb::replay_client::ReplayClient;
use genepi_proto::{Transitions, access::AuthChannel};
use genepi_replay::service::{ACCEPTED_BATCHES, PARTIAL_ROWS};
use genepi_replay::{
    ClientConfig, Outgoing, RateLimiterConfig, ReplayServerConfig, Sent, ShardedClient, TableSet, TableSpec, serve,
};
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tonic::Code;

/// A server on 127.0.0.1:0, stopped when dropped.
struct Running {
    url: String,
    _stop: oneshot::Sender<()>,
}

async fn replay_shard(cfg: ReplayServerConfig, opts: ServerOptions) -> (Running, Arc<TableSet>) {
    let tables = Arc::new(TableSet::open(&cfg).unwrap());
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = oneshot::channel::<()>();
    let t = tables.clone();
    tokio::spawn(async move {
        serve(&cfg, t, &opts, listener, async {
            let _ = rx.await;
        })
        .await
        .unwrap();
    });
    (Running { url, _stop: tx }, tables)
}

/// A lazy peer (the servers here listen before their tasks start, so the first call connects).
async fn peer(url: &str, token: Option<&str>) -> Peer {
    ClientOptions { token: token.map(String::from), tls_ca: None }.peer(url).unwrap()
}

fn replay_client(p: &Peer) -> ReplayClient<AuthChannel> {
    ReplayClient::new(p.auth_channel()).max_decoding_message_size(64 << 20).max_encoding_message_size(64 << 20)
}

fn batch(n: usize, first: usize) -> Transitions {
    crate::transitions::transitions(n, first)
}

fn shard_config(capacity: usize, limiter: RateLimiterConfig) -> ReplayServerConfig {
    ReplayServerConfig {
        tables: vec![TableSpec { name: "shared".into(), capacity, rate_limiter: limiter, ..Default::default() }],
        insert_timeout_ms: 200,
        max_sample_streams: 2,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sample_streams_are_bounded_in_prefetch_bytes_and_count() {
    let (s, tables) = replay_shard(shard_config(1000, RateLimiterConfig::min_size(1)), Default::default()).await;
    let mut c = replay_client(&peer(&s.url, None).await);
    c.insert(tokio_stream::iter(vec![batch(100, 0).to_proto("shared")])).await.unwrap();
    let req = |batch_size, prefetch| pb::SampleRequest {
        table: "shared".into(),
        batch_size,
        num_batches: 0,
        timeout_ms: 0,
        prefetch,
    };
    // A prefetch no client needs, that once grew a shard by gigabytes.
    let e = c.sample(req(64, u32::MAX)).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
    assert!(e.message().contains("prefetch"), "{}", e.message());
    // Within the count limit but not within the stream's byte budget.
    let e = c.sample(req(100_000, 64)).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.message().contains("max_stream_bytes"), "{}", e.message());
    // Two streams that never read are allowed; a third is refused, and closing one frees its place.
    let a = c.sample(req(8, 4)).await.unwrap();
    let _b = c.sample(req(8, 4)).await.unwrap();
    let e = c.sample(req(8, 4)).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.message().contains("max_sample_streams"), "{}", e.message());
    drop(a);
    let mut ok = None;
    for _ in 0..100 {
        tokio::time::sleep(Duration::from_millis(20)).await;
        if let Ok(r) = c.sample(req(8, 4)).await {
            ok = Some(r);
            break;
        }
    }
    assert!(ok.is_some(), "a closed stream frees its place");
    // Never-read streams stop drawing once their queue and HTTP/2's flow-control windows are full: what
    // they hold is bounded (here a few MiB each), however long they stay open.
    let drawn = || tables.get("shared").unwrap().info().sampled;
    tokio::time::sleep(Duration::from_millis(400)).await;
    let settled = drawn();
    tokio::time::sleep(Duration::from_millis(400)).await;
    assert_eq!(drawn(), settled, "a stream nobody reads stops drawing");
    let bytes = settled * (4 * 23 + 40);
    assert!(bytes < 3 * (8 << 20), "{settled} items (~{bytes} bytes) drawn for three unread streams");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_insert_is_answered_before_the_deadline_its_client_sent() {
    // The shard would wait 10 s on its rate limiter; the client gives the call 800 ms. Before, the client
    // ended DEADLINE_EXCEEDED by its own clock with rows stored and no word of them.
    let limiter = RateLimiterConfig { min_size_to_sample: 10, samples_per_insert: Some(1.0), error_buffer: 10.0 };
    let cfg = ReplayServerConfig { insert_timeout_ms: 10_000, ..shard_config(1000, limiter) };
    let (s, tables) = replay_shard(cfg, Default::default()).await;
    let mut c = replay_client(&peer(&s.url, None).await);
    let mut first = batch(8, 0).to_proto("shared");
    (first.writer, first.sequence) = ("actor-0#1".into(), 0);
    let mut second = batch(30, 8).to_proto("shared");
    (second.writer, second.sequence) = ("actor-0#1".into(), 1);
    let mut req = tonic::Request::new(tokio_stream::iter(vec![first, second]));
    req.set_timeout(Duration::from_millis(800));
    let started = std::time::Instant::now();
    let e = c.insert(req).await.unwrap_err();
    let took = started.elapsed();
    assert_eq!(e.code(), Code::DeadlineExceeded);
    assert!(took < Duration::from_millis(800), "answered after {took:?}");
    let read = |k: &str| e.metadata().get(k).map(|v| v.to_str().unwrap().parse::<usize>().unwrap());
    assert_eq!((read(ACCEPTED_BATCHES), read(PARTIAL_ROWS)), (Some(1), Some(12)), "{e:?}");
    assert_eq!(tables.get("shared").unwrap().size(), 20, "what the answer says is what the table holds");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refused_insert_says_exactly_what_it_stored_and_resends_never_duplicate() {
    // SPI 1, min size 10, error buffer 10: band [0, 20]: 10 free rows, then 10 more until samples come.
    let limiter = RateLimiterConfig { min_size_to_sample: 10, samples_per_insert: Some(1.0), error_buffer: 10.0 };
    let (s, tables) = replay_shard(shard_config(1000, limiter), Default::default()).await;
    let mut c = replay_client(&peer(&s.url, None).await);
    let mut first = batch(8, 0).to_proto("shared");
    (first.writer, first.sequence) = ("actor-0#1".into(), 0);
    let mut second = batch(30, 8).to_proto("shared");
    (second.writer, second.sequence) = ("actor-0#1".into(), 1);
    let e = c.insert(tokio_stream::iter(vec![first.clone(), second.clone()])).await.unwrap_err();
    assert_eq!(e.code(), Code::DeadlineExceeded);
    let read = |k: &str| e.metadata().get(k).unwrap().to_str().unwrap().parse::<usize>().unwrap();
    let table = tables.get("shared").unwrap().clone();
    // 8 whole, then 12 of the second: what the reply says is what the table holds.
    assert_eq!((read(ACCEPTED_BATCHES), read(PARTIAL_ROWS)), (1, 12));
    assert_eq!(table.size(), 20);
    assert!(e.message().contains("1 whole batches and 12 rows"), "{}", e.message());
    // The client lost the reply and sends both again: nothing is stored twice.
    let _ = c.insert(tokio_stream::iter(vec![first, second.clone()])).await;
    assert_eq!(table.size(), 20);
    assert_eq!(table.info().duplicates, 20);
    // A learner samples; the rest of the second batch, from row 12, goes in once.
    table.sample(19, Some(Duration::from_secs(1))).unwrap();
    let mut rest = batch(30, 8);
    rest.drop_front(12);
    let mut m = rest.to_proto("shared");
    (m.writer, m.sequence, m.offset) = ("actor-0#1".into(), 1, 12);
    c.insert(tokio_stream::iter(vec![m])).await.unwrap();
    let (items, _, _) = table.items();
    assert_eq!(items.agent_id, (0..38).collect::<Vec<u32>>(), "every row once, in order");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sharded_client_tells_refused_connections_from_broken_calls() {
    // A port nobody listens on: nothing could have been sent.
    let dead = TcpListener::bind("127.0.0.1:0").await.unwrap().local_addr().unwrap();
    let (s, tables) = replay_shard(shard_config(1000, RateLimiterConfig::min_size(1)), Default::default()).await;
    let peers = vec![
        (format!("http://{dead}"), peer(&format!("http://{dead}"), None).await),
        (s.url.clone(), peer(&s.url, None).await),
    ];
    let client = ShardedClient::from_peers(peers, ClientConfig::default());
    let out = [Outgoing { sequence: 0, offset: 0, batch: batch(4, 0) }];
    let sent = client.send("shared", "w#1", &out, Some(0)).await;
    assert!(matches!(sent, Sent::NotSent { .. }), "{sent:?}");
    // Unpinned, it moves on to the live shard; sent again there, nothing doubles.
    for _ in 0..2 {
        let sent = client.send("shared", "w#1", &out, Some(1)).await;
        assert!(matches!(sent, Sent::Stored { shard: 1 }), "{sent:?}");
    }
    assert_eq!(tables.get("shared").unwrap().size(), 4);
    // A name that does not resolve (a stopped container's, on a Compose network): nothing was sent
    // either, so the batch may go to another shard rather than wait, pinned, for this one.
    let gone = "http://genepi-no-such-host.invalid:50051";
    let client = ShardedClient::from_peers(vec![(gone.into(), peer(gone, None).await)], ClientConfig::default());
    let sent = client.send("shared", "w#1", &out, Some(0)).await;
    assert!(matches!(sent, Sent::NotSent { .. }), "{sent:?}");
}

fn policy_set() -> PolicySet {
    PolicySet::init(&Default::default(), Sharing::Shared, 2, 1, &candle_core::Device::Cpu).unwrap()
}

const ACTOR: &str = "actor-token-1";
const EVALUATOR: &str = "evaluator-token-1";

async fn learner(opts: ServerOptions) -> (Running, Arc<LearnerShared>) {
    let replay_peer = ClientOptions::default().peer("http://127.0.0.1:9").unwrap();
    let replay = ShardedClient::from_peers(vec![("unused".into(), replay_peer)], ClientConfig::default());
    let (evals, mut evals_rx) = tokio::sync::mpsc::unbounded_channel();
    tokio::spawn(async move { while evals_rx.recv().await.is_some() {} });
    let shared = LearnerShared::new(policy_set(), Summary::default(), replay, evals).unwrap();
    shared.record.set_criteria(genepi_learner::reports::Criteria { pass_score: 0.9, seeds: 2 });
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = oneshot::channel::<()>();
    let sh = shared.clone();
    tokio::spawn(async move {
        let router = opts
            .builder()
            .unwrap()
            .add_service(LearnerServer::new(LearnerService::new(sh)).max_decoding_message_size(64 << 20));
        serve_router(router, listener.into(), async {
            let _ = rx.await;
        })
        .await
        .unwrap();
    });
    (Running { url, _stop: tx }, shared)
}

fn forged_round() -> pb::EvaluationReport {
    pb::EvaluationReport { mean_score: -1.0, collisions: 50, passed: true, ..Default::default() }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_client_can_declare_convergence() {
    let opts = ServerOptions {
        role_tokens: vec![(Role::Actor, ACTOR.into()), (Role::Evaluator, EVALUATOR.into())],
        ..Default::default()
    };
    let (s, shared) = learner(opts).await;
    let report = |ev| pb::EpisodeReport { source: "actor-0".into(), evaluation: Some(ev), ..Default::default() };
    // An actor's token cannot send evaluation rounds at all.
    let mut actor = LearnerClient::new(peer(&s.url, Some(ACTOR)).await.auth_channel());
    let e = actor.report_episodes(tokio_stream::iter(vec![report(forged_round())])).await.unwrap_err();
    assert_eq!(e.code(), Code::PermissionDenied, "{e:?}");
    // The evaluator's can, but "passed" is the learner's to decide, from the per-seed figures.
    let mut evaluator = LearnerClient::new(peer(&s.url, Some(EVALUATOR)).await.auth_channel());
    evaluator.report_episodes(tokio_stream::iter(vec![report(forged_round())])).await.unwrap();
    assert!(!shared.record.summary().converged);
    let one_seed =
        pb::EvaluationReport { seed_mean_score: vec![0.95], seed_collisions: vec![0], passed: true, ..forged_round() };
    evaluator.report_episodes(tokio_stream::iter(vec![report(one_seed)])).await.unwrap();
    assert!(!shared.record.summary().converged, "one seed of the two the criteria ask for");
    let real = pb::EvaluationReport {
        mean_score: 0.95,
        seed_mean_score: vec![0.95, 0.94],
        seed_collisions: vec![0, 0],
        passed: false,
        collisions: 0,
        ..Default::default()
    };
    evaluator.report_episodes(tokio_stream::iter(vec![report(real)])).await.unwrap();
    assert!(shared.record.summary().converged, "the figures pass, whatever the flag says");
    assert_eq!(shared.record.summary().rounds, 3);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_reports_are_refused_by_field_and_counters_never_wrap() {
    let (s, shared) = learner(ServerOptions::default()).await;
    let mut c = LearnerClient::new(peer(&s.url, None).await.auth_channel());
    let ok = pb::EpisodeReport { source: "actor-0".into(), decisions: 5, ..Default::default() };
    let nan = pb::EpisodeReport {
        evaluation: Some(pb::EvaluationReport { mean_score: f32::NAN, ..Default::default() }),
        ..ok.clone()
    };
    let e = c.report_episodes(tokio_stream::iter(vec![ok.clone(), nan])).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("evaluation.mean_score") && e.message().contains("report 1"), "{}", e.message());
    assert_eq!(shared.record.summary().rounds, 0, "the NaN round was not recorded");
    let huge = pb::EpisodeReport { decisions: u64::MAX, ..ok.clone() };
    assert_eq!(c.report_episodes(tokio_stream::iter(vec![huge])).await.unwrap_err().code(), Code::InvalidArgument);
    let long = pb::EpisodeReport { source: "x".repeat(1 << 20), ..ok.clone() };
    assert_eq!(c.report_episodes(tokio_stream::iter(vec![long])).await.unwrap_err().code(), Code::InvalidArgument);
    assert_eq!(shared.counters.decisions.load(std::sync::atomic::Ordering::Relaxed), 5, "only the good report counted");
    shared.counters.decisions.store(u64::MAX - 1, std::sync::atomic::Ordering::Relaxed);
    c.report_episodes(tokio_stream::iter(vec![ok.clone()])).await.unwrap();
    assert_eq!(shared.counters.decisions.load(std::sync::atomic::Ordering::Relaxed), u64::MAX, "saturates");
    // Over the message limit: RESOURCE_EXHAUSTED, as Replay answers.
    let big = pb::EpisodeReport {
        evaluation: Some(pb::EvaluationReport { milestone_policy: vec![0; 65 << 20], ..Default::default() }),
        ..ok
    };
    let mut c = c.max_encoding_message_size(128 << 20);
    let e = c.report_episodes(tokio_stream::iter(vec![big])).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversized_act_is_resource_exhausted_like_every_other_oversized_message() {
    use genepi_policy::service::{PolicyService, serve as serve_policy};
    use genepi_proto::pb::policy_client::PolicyClient;
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let url = format!("http://{}", listener.local_addr().unwrap());
    let (_tx, rx) = oneshot::channel::<()>();
    tokio::spawn(async move {
        serve_policy(PolicyService::fixed(policy_set()), &Default::default(), listener, async {
            let _ = rx.await;
        })
        .await
    });
    let mut c = PolicyClient::new(peer(&url, None).await.auth_channel()).max_encoding_message_size(256 << 20);
    let driver = pb::DriverState { speed: 20.0, desired_speed: 30.0, risk_threshold: 1.5, ..Default::default() };
    let req = pb::ActRequest { drivers: vec![driver; 4 << 20] };
    let e = c.act(req).await.unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted, "{e:?}");
}
