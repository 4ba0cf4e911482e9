//! The Replay service in-process on 127.0.0.1:0: inserts, samples, every bad input with its code and
//! the table unchanged, checkpoints over restarts, and the sharded client across a lost shard.

use genepi_proto::pb::replay_client::ReplayClient;
use genepi_proto::{Transitions, pb};
use genepi_replay::{ClientConfig, RateLimiterConfig, ReplayServerConfig, ShardedClient, TableSet, TableSpec, serve};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::oneshot;
use tonic::Code;
use tonic::transport::Channel;

struct Shard {
    addr: String,
    stop: Option<oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<genepi_replay::Result<()>>,
}

impl Shard {
    async fn start(cfg: ReplayServerConfig) -> Shard {
        let tables = Arc::new(TableSet::open(&cfg).unwrap());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            serve(&cfg, tables, &Default::default(), listener, async {
                let _ = rx.await;
            })
            .await
        });
        Shard { addr, stop: Some(tx), task }
    }

    async fn client(&self) -> ReplayClient<Channel> {
        let c = crate::common::retry(&format!("connecting to shard {}", self.addr), 50, || {
            let addr = self.addr.clone();
            async move { ReplayClient::connect(addr).await.ok() }
        })
        .await;
        c.max_decoding_message_size(64 << 20).max_encoding_message_size(64 << 20)
    }

    async fn stop(mut self) {
        let _ = self.stop.take().unwrap().send(());
        tokio::time::timeout(Duration::from_secs(10), self.task)
            .await
            .expect("stops within the grace period")
            .unwrap()
            .unwrap();
    }
}

fn config(min_size: u64) -> ReplayServerConfig {
    ReplayServerConfig {
        tables: vec![TableSpec {
            name: "shared".into(),
            capacity: 1000,
            rate_limiter: RateLimiterConfig::min_size(min_size),
            ..Default::default()
        }],
        ..Default::default()
    }
}

fn batch(n: usize, first: usize) -> Transitions {
    crate::transitions::transitions(n, first)
}

async fn size(c: &mut ReplayClient<Channel>) -> (u64, u64) {
    let info = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    (info.tables[0].size, info.tables[0].rejected_batches)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn inserts_and_samples() {
    let shard = Shard::start(config(10)).await;
    let mut c = shard.client().await;
    let batches =
        vec![batch(8, 0).to_proto("shared"), batch(8, 8).to_proto("shared"), batch(16, 16).to_proto("shared")];
    let s = c.insert(tokio_stream::iter(batches)).await.unwrap().into_inner();
    assert_eq!((s.batches, s.transitions), (3, 32));
    let req =
        pb::SampleRequest { table: "shared".into(), batch_size: 8, num_batches: 5, timeout_ms: 1000, prefetch: 2 };
    let mut stream = c.sample(req).await.unwrap().into_inner();
    let mut got = 0;
    while let Some(m) = stream.message().await.unwrap() {
        assert_eq!((m.size, m.key.len(), m.probability.len(), m.weight.len()), (8, 8, 8, 8));
        assert!(m.key.iter().all(|&k| k < 32));
        Transitions::try_from(m).unwrap();
        got += 1;
    }
    assert_eq!(got, 5, "num_batches ends the stream");
    let info = c.info(pb::InfoRequest {}).await.unwrap().into_inner();
    assert_eq!((info.tables[0].size, info.tables[0].sampled), (32, 40));
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_gets_its_code_and_changes_nothing() {
    let mut cfg = config(1);
    cfg.max_message_bytes = 16 * 1024;
    let shard = Shard::start(cfg).await;
    let mut c = shard.client().await;
    c.insert(tokio_stream::iter(vec![batch(4, 0).to_proto("shared")])).await.unwrap();
    let cases: Vec<(pb::TransitionBatch, Code, &str)> = vec![
        (
            {
                let mut b = batch(4, 0).to_proto("shared");
                b.observation[3] = f32::NAN;
                b
            },
            Code::InvalidArgument,
            "observation[3]",
        ),
        (
            {
                let mut b = batch(4, 0).to_proto("shared");
                b.reward[0] = f32::INFINITY;
                b
            },
            Code::InvalidArgument,
            "reward[0]",
        ),
        (
            {
                let mut b = batch(4, 0).to_proto("shared");
                b.action.pop();
                b
            },
            Code::InvalidArgument,
            "action",
        ),
        (
            {
                let mut b = batch(4, 0).to_proto("shared");
                b.size = 5;
                b
            },
            Code::InvalidArgument,
            "reward",
        ),
        (
            {
                let mut b = batch(4, 0).to_proto("shared");
                b.discount[2] = 1.5;
                b
            },
            Code::InvalidArgument,
            "discount[2]",
        ),
        (
            {
                // A well-formed batch of another observation size than the table's.
                let mut b = batch(1, 0).to_proto("shared");
                b.observation_dim = 3;
                b.observation.truncate(3);
                b.next_observation.truncate(3);
                b
            },
            Code::InvalidArgument,
            "observation_dim",
        ),
        (batch(0, 0).to_proto("shared"), Code::InvalidArgument, "empty"),
        (batch(2, 0).to_proto("nope"), Code::NotFound, "nope"),
        (batch(200, 0).to_proto("shared"), Code::ResourceExhausted, "too large"),
    ];
    for (bad, code, needle) in cases {
        let err = c.insert(tokio_stream::iter(vec![bad])).await.unwrap_err();
        assert_eq!(err.code(), code, "{needle}: {}", err.message());
        assert!(err.message().contains(needle), "{needle} not in {:?}", err.message());
        assert_eq!(size(&mut c).await.0, 4, "{needle}: the table is unchanged");
    }
    assert!(size(&mut c).await.1 >= 6, "rejections are counted");
    // Accepted batches before a rejected one stay stored, and the error says how many.
    let stream = vec![batch(3, 10).to_proto("shared"), batch(3, 13).to_proto("shared"), {
        let mut b = batch(3, 16).to_proto("shared");
        b.next_observation[0] = f32::NAN;
        b
    }];
    let err = c.insert(tokio_stream::iter(stream)).await.unwrap_err();
    assert_eq!(err.code(), Code::InvalidArgument);
    assert_eq!(err.metadata().get("genepi-accepted-batches").unwrap(), "2");
    assert_eq!(err.metadata().get("genepi-accepted-transitions").unwrap(), "6");
    assert_eq!(size(&mut c).await.0, 10);
    // Bad sample requests.
    let e =
        c.sample(pb::SampleRequest { table: "nope".into(), batch_size: 4, ..Default::default() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    let e =
        c.sample(pb::SampleRequest { table: "shared".into(), batch_size: 0, ..Default::default() }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c.checkpoint(pb::CheckpointRequest {}).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "no checkpoint dir");
    // The server kept serving throughout.
    c.insert(tokio_stream::iter(vec![batch(2, 30).to_proto("shared")])).await.unwrap();
    assert_eq!(size(&mut c).await.0, 12);
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn rate_limited_samples_time_out_with_deadline_exceeded() {
    let shard = Shard::start(config(100)).await;
    let mut c = shard.client().await;
    c.insert(tokio_stream::iter(vec![batch(4, 0).to_proto("shared")])).await.unwrap();
    let req = pb::SampleRequest { table: "shared".into(), batch_size: 4, num_batches: 1, timeout_ms: 50, prefetch: 1 };
    let mut s = c.sample(req).await.unwrap().into_inner();
    let err = s.message().await.unwrap_err();
    assert_eq!(err.code(), Code::DeadlineExceeded);
    assert!(err.message().contains("min size 100"), "{}", err.message());
    shard.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn checkpoints_survive_a_restart_and_sample_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(20);
    cfg.checkpoint_dir = Some(dir.path().to_path_buf());
    let shard = Shard::start(cfg.clone()).await;
    let mut c = shard.client().await;
    c.insert(tokio_stream::iter(vec![batch(30, 0).to_proto("shared")])).await.unwrap();
    let r = c.checkpoint(pb::CheckpointRequest {}).await.unwrap().into_inner();
    assert_eq!((r.items, r.paths.len()), (30, 1));
    c.insert(tokio_stream::iter(vec![batch(5, 30).to_proto("shared")])).await.unwrap();
    // Shutdown writes a final checkpoint with all 35.
    shard.stop().await;
    let shard = Shard::start(cfg).await;
    let mut c = shard.client().await;
    assert_eq!(size(&mut c).await.0, 35);
    let req = pb::SampleRequest { table: "shared".into(), batch_size: 8, num_batches: 1, timeout_ms: 500, prefetch: 1 };
    let m = c.sample(req).await.unwrap().into_inner().message().await.unwrap().unwrap();
    assert_eq!(m.size, 8, "sampling works at once after the restore");
    shard.stop().await;
    // A corrupt checkpoint stops the shard from starting.
    let path = dir.path().join("shared.replay");
    let mut bytes = std::fs::read(&path).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 1;
    std::fs::write(&path, bytes).unwrap();
    let mut cfg = config(20);
    cfg.checkpoint_dir = Some(dir.path().to_path_buf());
    let err = TableSet::open(&cfg).unwrap_err().to_string();
    assert!(err.contains("checksum"), "{err}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sharded_client_keeps_going_when_a_shard_stops() {
    let a = Shard::start(config(10)).await;
    let b = Shard::start(config(10)).await;
    a.client().await;
    b.client().await;
    let cfg = ClientConfig {
        backoff_min: Duration::from_millis(20),
        backoff_max: Duration::from_millis(200),
        ..Default::default()
    };
    let client = ShardedClient::connect_lazy(&[a.addr.clone(), b.addr.clone()], cfg, &Default::default()).unwrap();
    let mut used = [0; 2];
    for k in 0..8 {
        used[client.insert("shared", &batch(16, 16 * k)).await.unwrap()] += 1;
    }
    assert_eq!(used, [4, 4], "inserts spread round-robin");
    let mut sampler = client.sampler("shared", 8, 4);
    let mut from = [0; 2];
    while from[0] == 0 || from[1] == 0 {
        let (s, batch) = tokio::time::timeout(Duration::from_secs(5), sampler.next()).await.unwrap().unwrap();
        assert_eq!(batch.len(), 8);
        from[s] += 1;
    }
    // Shard b goes away mid-run: samples keep coming from a, inserts re-route to a.
    b.stop().await;
    // Batches b had already sent may still be in flight; after them, only a's come, without a stall.
    let mut run_of_a = 0;
    let mut total = 0;
    while run_of_a < 50 {
        let (s, _) = tokio::time::timeout(Duration::from_secs(5), sampler.next()).await.expect("no stall").unwrap();
        run_of_a = if s == 0 { run_of_a + 1 } else { 0 };
        total += 1;
        assert!(total < 2000, "shard b's batches never stopped");
    }
    for k in 0..4 {
        assert_eq!(client.insert("shared", &batch(4, 200 + 4 * k)).await.unwrap(), 0);
    }
    drop(sampler);
    a.stop().await;
}
