//! Access control and TLS on real loopback servers: a protected call without the token gets
//! UNAUTHENTICATED and changes nothing, with the token it works, open calls stay open unless
//! `token_all`, health stays open always; a TLS client with the right CA connects and others are refused.

use genepi_learner::service::{LearnerService, LearnerShared};
use genepi_learner::summary::Summary;
use genepi_policy::service::{PolicyService, serve as serve_policy};
use genepi_policy::{PolicySet, Sharing};
use genepi_proto::access::{ClientOptions, Peer, ServerOptions};
use genepi_proto::grpc::serve_router;
use genepi_proto::pb;
use genepi_proto::pb::learner_client::LearnerClient;
use genepi_proto::pb::learner_server::LearnerServer;
use genepi_proto::pb::policy_client::PolicyClient;
use genepi_proto::pb::replay_client::ReplayClient;
use genepi_proto::{Transitions, access::AuthChannel};
use genepi_replay::{ClientConfig, RateLimiterConfig, ReplayServerConfig, ShardedClient, TableSet, TableSpec, serve};
use std::future::Future;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tonic::Code;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;

const TOKEN: &str = "s3cret-token";

/// A server started on 127.0.0.1:0 by `start`, stopped when dropped.
struct Running {
    port: u16,
    _stop: oneshot::Sender<()>,
}

async fn spawn<F, Fut>(start: F) -> Running
where
    F: FnOnce(TcpListener, oneshot::Receiver<()>) -> Fut,
    Fut: Future<Output = ()> + Send + 'static,
{
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = listener.local_addr().unwrap().port();
    let (tx, rx) = oneshot::channel();
    tokio::spawn(start(listener, rx));
    Running { port, _stop: tx }
}

async fn stopped(rx: oneshot::Receiver<()>) {
    let _ = rx.await;
}

fn server(token_all: bool) -> ServerOptions {
    ServerOptions { token: Some(TOKEN.into()), token_all, ..Default::default() }
}

async fn replay(opts: ServerOptions, checkpoints: Option<&Path>) -> Running {
    let cfg = ReplayServerConfig {
        tables: vec![TableSpec {
            name: "shared".into(),
            capacity: 100,
            rate_limiter: RateLimiterConfig::min_size(1),
            ..Default::default()
        }],
        checkpoint_dir: checkpoints.map(Path::to_path_buf),
        ..Default::default()
    };
    let tables = Arc::new(TableSet::open(&cfg).unwrap());
    spawn(|l, rx| async move {
        serve(&cfg, tables, &opts, l, stopped(rx)).await.unwrap();
    })
    .await
}

/// A client presenting `token` (or none) to `url`, waiting until the server answers health checks.
async fn peer(url: &str, opts: &ClientOptions) -> Peer {
    let peer = opts.peer(url).unwrap();
    let health = HealthClient::new(peer.channel.clone());
    crate::common::retry(&format!("{url}'s health check"), 100, || {
        let mut h = health.clone();
        async move { h.check(HealthCheckRequest { service: String::new() }).await.ok() }
    })
    .await;
    peer
}

fn with_token(token: Option<&str>) -> ClientOptions {
    ClientOptions { token: token.map(Into::into), tls_ca: None }
}

fn batch(n: usize) -> pb::TransitionBatch {
    transitions(n).to_proto("shared")
}

fn transitions(n: usize) -> Transitions {
    crate::transitions::transitions(n, 0)
}

fn replay_client(p: &Peer) -> ReplayClient<AuthChannel> {
    ReplayClient::new(p.auth_channel())
}

async fn size(c: &mut ReplayClient<AuthChannel>) -> u64 {
    c.info(pb::InfoRequest {}).await.unwrap().into_inner().tables[0].size
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_writes_need_the_token_and_change_nothing_without_it() {
    let dir = tempfile::tempdir().unwrap();
    let s = replay(server(false), Some(dir.path())).await;
    let url = format!("http://127.0.0.1:{}", s.port);
    let mut anon = replay_client(&peer(&url, &with_token(None)).await);
    let mut wrong = replay_client(&peer(&url, &with_token(Some("guess"))).await);
    let mut good = replay_client(&peer(&url, &with_token(Some(TOKEN))).await);

    for c in [&mut anon, &mut wrong] {
        let e = c.insert(tokio_stream::iter(vec![batch(4)])).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{e}");
        assert!(e.message().contains("Replay/Insert"), "{e}");
        let e = c.checkpoint(pb::CheckpointRequest {}).await.unwrap_err();
        assert_eq!(e.code(), Code::Unauthenticated, "{e}");
        let e = c.sample(pb::SampleRequest { table: "shared".into(), batch_size: 1, ..Default::default() });
        assert_eq!(e.await.unwrap_err().code(), Code::Unauthenticated);
    }
    // Info is open, and shows that nothing was written or checkpointed.
    assert_eq!(size(&mut anon).await, 0);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "no checkpoint was written");

    let s = good.insert(tokio_stream::iter(vec![batch(4)])).await.unwrap().into_inner();
    assert_eq!(s.transitions, 4);
    assert_eq!(size(&mut anon).await, 4);
    good.checkpoint(pb::CheckpointRequest {}).await.unwrap();
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "the checkpoint was written");

    // The sharded client (actors, learner) names the refusal instead of calling the shard unreachable.
    let sharded = ShardedClient::from_peers(
        vec![(url.clone(), with_token(Some("guess")).peer(&url).unwrap())],
        ClientConfig::default(),
    );
    let e = sharded.insert("shared", &transitions(2)).await.unwrap_err();
    assert!(matches!(e, genepi_replay::Error::Refused(_)), "{e}");
    assert_eq!(size(&mut anon).await, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn token_all_closes_reads_but_never_health() {
    let s = replay(server(true), None).await;
    let url = format!("http://127.0.0.1:{}", s.port);
    let anon = peer(&url, &with_token(None)).await; // the health check inside `peer` passes without a token
    let e = replay_client(&anon).info(pb::InfoRequest {}).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let good = peer(&url, &with_token(Some(TOKEN))).await;
    assert_eq!(size(&mut replay_client(&good)).await, 0);
}

fn policy_set() -> PolicySet {
    PolicySet::init(&Default::default(), Sharing::Shared, 1, 1, &candle_core::Device::Cpu).unwrap()
}

fn act_request() -> pb::ActRequest {
    pb::ActRequest {
        drivers: vec![pb::DriverState {
            speed: 20.0,
            desired_speed: 30.0,
            risk_threshold: 1.5,
            zone_speeds: vec![],
            leaders: vec![],
            speed_limit: None,
        }],
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn act_stays_open_unless_token_all() {
    for all in [false, true] {
        let s = spawn(|l, rx| async move {
            serve_policy(PolicyService::fixed(policy_set()), &server(all), l, stopped(rx)).await.unwrap();
        })
        .await;
        let url = format!("http://127.0.0.1:{}", s.port);
        let mut anon = PolicyClient::new(peer(&url, &with_token(None)).await.auth_channel());
        let r = anon.act(act_request()).await;
        if all {
            assert_eq!(r.unwrap_err().code(), Code::Unauthenticated);
            let e = anon.describe(pb::DescribeRequest {}).await.unwrap_err();
            assert_eq!(e.code(), Code::Unauthenticated);
            let mut good = PolicyClient::new(peer(&url, &with_token(Some(TOKEN))).await.auth_channel());
            assert_eq!(good.act(act_request()).await.unwrap().into_inner().acceleration.len(), 1);
        } else {
            assert_eq!(r.unwrap().into_inner().acceleration.len(), 1);
            anon.describe(pb::DescribeRequest {}).await.unwrap();
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn learner_parameters_and_reports_need_the_token() {
    let replay_peer = with_token(None).peer("http://127.0.0.1:9").unwrap();
    let replay = ShardedClient::from_peers(vec![("unused".into(), replay_peer)], ClientConfig::default());
    let (evals, _evals_rx) = tokio::sync::mpsc::unbounded_channel();
    let shared = LearnerShared::new(policy_set(), Summary::default(), replay, evals).unwrap();
    let s = spawn(|l, rx| async move {
        let (_, health) = tonic_health::server::health_reporter();
        let router = server(false)
            .builder()
            .unwrap()
            .add_service(health)
            .add_service(LearnerServer::new(LearnerService::new(shared)));
        serve_router(router, l.into(), stopped(rx)).await.unwrap();
    })
    .await;
    let url = format!("http://127.0.0.1:{}", s.port);
    let mut anon = LearnerClient::new(peer(&url, &with_token(None)).await.auth_channel());
    let mut good = LearnerClient::new(peer(&url, &with_token(Some(TOKEN))).await.auth_channel());
    let report = || pb::EpisodeReport { source: "actor-0".into(), decisions: 7, ..Default::default() };

    let e = anon.parameters(pb::ParametersRequest::default()).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    let e = anon.report_episodes(tokio_stream::iter(vec![report()])).await.unwrap_err();
    assert_eq!(e.code(), Code::Unauthenticated);
    // Status is a read: open, and it shows the refused report was not counted.
    assert_eq!(anon.status(pb::StatusRequest {}).await.unwrap().into_inner().decisions, 0);

    let mut params = good.parameters(pb::ParametersRequest::default()).await.unwrap().into_inner();
    assert_eq!(params.message().await.unwrap().unwrap().version, 0);
    good.report_episodes(tokio_stream::iter(vec![report()])).await.unwrap();
    assert_eq!(anon.status(pb::StatusRequest {}).await.unwrap().into_inner().decisions, 7);

    // An actor or evaluator with a wrong token stops at once with the reason, instead of waiting forever.
    let (_stop_tx, mut stop) = tokio::sync::watch::channel(false);
    let wrong = with_token(Some("guess")).peer(&url).unwrap();
    let first = genepi_actor::parameters::first_parameters(wrong, "actor-x", &mut stop);
    let e = tokio::time::timeout(Duration::from_secs(5), first).await.expect("no retrying").unwrap_err();
    assert!(e.to_string().contains("refused this client's credentials"), "{e}");
}

/// A CA, and a certificate for `localhost` it signed, written as PEM files into `dir`.
fn certificates(dir: &Path, name: &str) -> (std::path::PathBuf, std::path::PathBuf, std::path::PathBuf) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let key = KeyPair::generate().unwrap();
    let cert = CertificateParams::new(vec!["localhost".to_string()]).unwrap().signed_by(&key, &ca).unwrap();
    let paths = (dir.join(format!("{name}-ca.pem")), dir.join(format!("{name}.pem")), dir.join(format!("{name}.key")));
    std::fs::write(&paths.0, ca.pem()).unwrap();
    std::fs::write(&paths.1, cert.pem()).unwrap();
    std::fs::write(&paths.2, key.serialize_pem()).unwrap();
    paths
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_clients_need_the_right_ca() {
    let dir = tempfile::tempdir().unwrap();
    let (ca, cert, key) = certificates(dir.path(), "server");
    let (other_ca, _, _) = certificates(dir.path(), "other");
    let opts = ServerOptions { tls_cert: Some(cert), tls_key: Some(key), ..Default::default() };
    let s = replay(opts, None).await;
    let url = format!("https://localhost:{}", s.port);

    let right = ClientOptions { token: None, tls_ca: Some(ca) };
    let mut c = replay_client(&peer(&url, &right).await);
    assert_eq!(size(&mut c).await, 0);

    let wrong = ClientOptions { token: None, tls_ca: Some(other_ca) };
    let e = replay_client(&wrong.peer(&url).unwrap()).info(pb::InfoRequest {}).await.unwrap_err();
    assert_eq!(e.code(), Code::Unavailable, "a certificate from another CA is refused: {e}");
    let plain = with_token(None).peer(&format!("http://localhost:{}", s.port)).unwrap();
    assert!(replay_client(&plain).info(pb::InfoRequest {}).await.is_err(), "plain text is refused");
    assert!(with_token(None).peer(&url).is_err(), "https without a CA is a configuration error");
}
