//! The services' measurements behind `genepi bench replay`, `policy` and `replay-load`: a replay table
//! in-process and one shard over loopback gRPC, the policy service's latency and throughput on
//! loopback, and the load of many writers beside hostile readers on a running shard. Each returns its
//! figures; the command line renders them.

use crate::error::{Error, Result};
use genepi_learner::random_batch;
use genepi_policy::service::{PolicyService, serve as serve_policy};
use genepi_proto::pb;
use genepi_proto::pb::policy_client::PolicyClient;
use genepi_proto::pb::replay_client::ReplayClient;
use genepi_replay::{
    RateLimiterConfig, ReplayServerConfig, SampledBatch, Table, TableConfig, TableSet, TableSpec, serve,
};
use std::future::Future;
use std::sync::Arc;
use std::time::{Duration, Instant};
use tonic::transport::Channel;

/// A measurement that failed: what it was doing and what went wrong.
fn failed(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Ended { role: format!("the benchmark ({what})"), problem: e.to_string() }
}

/// Runs `f` for `dur`; returns how many units it counted per second.
async fn rate<F: Future<Output = Result<u64>>>(dur: Duration, mut f: impl FnMut() -> F) -> Result<f64> {
    let (start, mut n) = (Instant::now(), 0u64);
    while start.elapsed() < dur {
        n += f().await?;
    }
    Ok(n as f64 / start.elapsed().as_secs_f64())
}

/// One replay figure: where (`in-process Table`, `gRPC, 1 shard`), what, and how many per second.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayRate {
    /// The path measured.
    pub path: &'static str,
    /// The operation (`insert, batches of 256`).
    pub operation: String,
    /// Transitions per second for inserts, batches per second for samples.
    pub per_second: f64,
    /// Whether `per_second` counts batches (samples) rather than transitions.
    pub batches: bool,
}

fn big_table() -> TableConfig {
    TableConfig { capacity: 1_000_000, rate_limiter: RateLimiterConfig::min_size(1), ..Default::default() }
}

/// Inserts and samples of a table in this process, then of one shard over loopback gRPC (inserts
/// streamed and one call each, batches of 256 and 1,024; sample streams of 64), each for `seconds`.
pub fn replay(seconds: f64) -> Result<Vec<ReplayRate>> {
    let dur = Duration::from_secs_f64(seconds);
    let mut out = Vec::new();
    let table = Table::new(big_table(), 1)?;
    for b in [256usize, 1024] {
        let batch = random_batch(b, 3);
        let (start, mut n) = (Instant::now(), 0u64);
        while start.elapsed() < dur {
            table.insert(&batch, None)?;
            n += b as u64;
        }
        let per_second = n as f64 / start.elapsed().as_secs_f64();
        out.push(ReplayRate {
            path: "in-process Table",
            operation: format!("insert, batches of {b}"),
            per_second,
            batches: false,
        });
    }
    let mut sampled = SampledBatch::default();
    let (start, mut n) = (Instant::now(), 0u64);
    while start.elapsed() < dur {
        table.sample_into(64, &mut sampled, None)?;
        n += 1;
    }
    let per_second = n as f64 / start.elapsed().as_secs_f64();
    out.push(ReplayRate {
        path: "in-process Table",
        operation: "sample, batches of 64".into(),
        per_second,
        batches: true,
    });
    crate::runtime::build("genepi-io")?.block_on(shard_rates(dur, &mut out))?;
    Ok(out)
}

/// Connects to `addr` once it answers (a server started in this process a moment ago).
async fn connected(addr: &str) -> Result<Channel> {
    let endpoint = tonic::transport::Endpoint::from_shared(addr.to_owned()).map_err(|e| failed("connecting", e))?;
    for _ in 0..500 {
        if let Ok(c) = endpoint.connect().await {
            return Ok(c);
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    Err(Error::Ended { role: format!("the benchmark's server at {addr}"), problem: "never answered in 5 s".into() })
}

async fn loopback() -> Result<(tokio::net::TcpListener, String)> {
    let listener =
        tokio::net::TcpListener::bind("127.0.0.1:0").await.map_err(Error::system("binding a loopback port"))?;
    let addr = listener.local_addr().map_err(Error::system("binding a loopback port"))?;
    Ok((listener, format!("http://{addr}")))
}

async fn shard_rates(dur: Duration, out: &mut Vec<ReplayRate>) -> Result<()> {
    let cfg = ReplayServerConfig {
        tables: vec![TableSpec {
            capacity: 1_000_000,
            rate_limiter: RateLimiterConfig::min_size(1),
            ..Default::default()
        }],
        ..Default::default()
    };
    let tables = Arc::new(TableSet::open(&cfg)?);
    let (listener, addr) = loopback().await?;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        serve(&cfg, tables, &Default::default(), listener, async {
            let _ = stopped.await;
        })
        .await
    });
    let client = ReplayClient::new(connected(&addr).await?)
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20);
    let grpc = "gRPC, 1 shard";
    for b in [256usize, 1024] {
        let msg = random_batch(b, 4).to_proto("shared");
        // Streamed: one Insert call carrying many batches (how a long-lived writer sends).
        let per_second = rate(dur, || {
            let (mut c, batches) = (client.clone(), vec![msg.clone(); 64]);
            async move {
                Ok(c.insert(tokio_stream::iter(batches))
                    .await
                    .map_err(|e| failed("insert", e))?
                    .into_inner()
                    .transitions)
            }
        })
        .await?;
        out.push(ReplayRate {
            path: grpc,
            operation: format!("insert, batches of {b}, streamed"),
            per_second,
            batches: false,
        });
        // One call per batch (what the sharded client does, for an exact receipt per batch).
        let per_second = rate(dur, || {
            let (mut c, one) = (client.clone(), msg.clone());
            async move {
                Ok(c.insert(tokio_stream::once(one)).await.map_err(|e| failed("insert", e))?.into_inner().transitions)
            }
        })
        .await?;
        out.push(ReplayRate {
            path: grpc,
            operation: format!("insert, batches of {b}, one call each"),
            per_second,
            batches: false,
        });
    }
    let req = pb::SampleRequest { table: "shared".into(), batch_size: 64, num_batches: 0, timeout_ms: 0, prefetch: 16 };
    let mut stream = client.clone().sample(req).await.map_err(|e| failed("sample", e))?.into_inner();
    for _ in 0..100 {
        stream.message().await.map_err(|e| failed("sample", e))?;
    }
    let (start, mut n) = (Instant::now(), 0u64);
    while start.elapsed() < dur {
        stream.message().await.map_err(|e| failed("sample", e))?;
        n += 1;
    }
    let per_second = n as f64 / start.elapsed().as_secs_f64();
    out.push(ReplayRate { path: grpc, operation: "sample stream, batches of 64".into(), per_second, batches: true });
    drop(stream);
    let _ = stop.send(());
    server.await.map_err(|e| failed("the shard", e))??;
    Ok(())
}

/// What the policy service did on loopback.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyRates {
    /// Single-driver `Act` latency, median and 99th percentile, µs.
    pub p50_us: f64,
    /// The 99th percentile, µs.
    pub p99_us: f64,
    /// Single-driver calls per second from one client, one at a time.
    pub calls_per_second: f64,
    /// Actions per second answered to `clients` clients sending batches of 100 drivers.
    pub actions_per_second: f64,
    /// The clients of the throughput measurement.
    pub clients: usize,
}

fn probe_driver(k: usize) -> pb::DriverState {
    pb::DriverState {
        speed: 25.0 + (k % 10) as f32,
        desired_speed: 36.0,
        risk_threshold: 1.5,
        zone_speeds: vec![30.0, 31.0],
        leaders: vec![pb::Leader { gap: 20.0 + k as f32 % 30.0, speed: 28.0 }, pb::Leader { gap: 40.0, speed: 30.0 }],
        speed_limit: None,
    }
}

/// An untrained shared policy served on 127.0.0.1 in this process: single-driver latency for `seconds`,
/// then throughput with batches of 100 drivers from `clients` clients for `seconds`.
pub fn policy(seconds: f64, clients: usize) -> Result<PolicyRates> {
    let dur = Duration::from_secs_f64(seconds);
    let set = genepi_policy::PolicySet::init(
        &Default::default(),
        genepi_policy::Sharing::Shared,
        1,
        1,
        &candle_core::Device::Cpu,
    )?;
    crate::runtime::build("genepi-io")?.block_on(async {
        let (listener, addr) = loopback().await?;
        tokio::spawn(async move {
            serve_policy(PolicyService::fixed(set), &Default::default(), listener, std::future::pending()).await
        });
        let mut c = PolicyClient::new(connected(&addr).await?);
        let one = pb::ActRequest { drivers: vec![probe_driver(1)] };
        for _ in 0..200 {
            c.act(one.clone()).await.map_err(|e| failed("Act", e))?;
        }
        let mut lat = Vec::new();
        let start = Instant::now();
        while start.elapsed() < dur {
            let t0 = Instant::now();
            c.act(one.clone()).await.map_err(|e| failed("Act", e))?;
            lat.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        lat.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| lat[((lat.len() as f64 * p) as usize).min(lat.len() - 1)];
        let batch = pb::ActRequest { drivers: (0..100).map(probe_driver).collect() };
        let mut tasks = Vec::new();
        for _ in 0..clients {
            let (mut c, b) = (PolicyClient::new(connected(&addr).await?), batch.clone());
            tasks.push(tokio::spawn(async move {
                let (start, mut n) = (Instant::now(), 0u64);
                while start.elapsed() < dur {
                    n += c.act(b.clone()).await.map(|r| r.into_inner().acceleration.len() as u64).unwrap_or(0);
                }
                n as f64 / start.elapsed().as_secs_f64()
            }));
        }
        let mut actions_per_second = 0.0;
        for task in tasks {
            actions_per_second += task.await.map_err(|e| failed("a client", e))?;
        }
        Ok(PolicyRates {
            p50_us: q(0.5),
            p99_us: q(0.99),
            calls_per_second: lat.len() as f64 / dur.as_secs_f64(),
            actions_per_second,
            clients,
        })
    })
}

/// What a running shard did under [`replay_load`].
#[derive(Debug, Clone, PartialEq)]
pub struct Load {
    /// Transitions the insert streams had stored.
    pub stored: u64,
    /// Insert calls refused or failed.
    pub failed: u64,
    /// Hostile sample streams the shard held open.
    pub hostile_held: usize,
    /// Hostile sample streams it refused.
    pub hostile_refused: usize,
}

/// Loads the shard at `target`: `streams` long-lived insert streams into `table` (batches of 16 from
/// distinct writers, each paced by the shard's answers), beside `hostile` sample streams with the largest
/// prefetch allowed that are never read, for `seconds`.
pub fn replay_load(target: &str, streams: usize, hostile: usize, seconds: f64, table: &str) -> Result<Load> {
    crate::runtime::build("genepi-io")?.block_on(async {
        let connect = || async {
            let endpoint = tonic::transport::Endpoint::from_shared(target.to_owned())
                .map_err(|e| Error::Flag { flag: format!("--target {target}"), problem: e.to_string() })?;
            let channel = endpoint.connect().await.map_err(|e| failed("connecting to the shard", e))?;
            Ok::<_, Error>(
                ReplayClient::new(channel).max_decoding_message_size(64 << 20).max_encoding_message_size(64 << 20),
            )
        };
        // The hostile client has a connection of its own, as an attacker would: its unread streams hold
        // that connection's flow-control window, not the writers'.
        let hostile_client = connect().await?;
        let client = connect().await?;
        let end = Instant::now() + Duration::from_secs_f64(seconds);
        // Hostile readers first: they hold their streams open for the whole run.
        let mut held = Vec::new();
        let mut hostile_refused = 0;
        for _ in 0..hostile {
            let req = pb::SampleRequest {
                table: table.into(),
                batch_size: 1024,
                num_batches: 0,
                timeout_ms: 0,
                prefetch: 64,
            };
            match hostile_client.clone().sample(req).await {
                Ok(s) => held.push(s),
                Err(_) => hostile_refused += 1,
            }
        }
        let mut tasks = Vec::new();
        for w in 0..streams {
            let mut c = client.clone();
            let (table, writer) = (table.to_owned(), format!("load-{w}"));
            tasks.push(tokio::spawn(async move {
                let batch = random_batch(16, w as u64);
                let mut seq = 0u64;
                let (mut stored, mut failed) = (0u64, 0u64);
                while Instant::now() < end {
                    // One stream of 20 batches per call, then a new call (a writer's usual pattern).
                    let msgs: Vec<pb::TransitionBatch> = (0..20)
                        .map(|_| {
                            let mut m = batch.to_proto(&table);
                            (m.writer, m.sequence) = (writer.clone(), seq);
                            seq += 1;
                            m
                        })
                        .collect();
                    match c.insert(tokio_stream::iter(msgs)).await {
                        Ok(r) => stored += r.into_inner().transitions,
                        Err(_) => {
                            failed += 1;
                            tokio::time::sleep(Duration::from_millis(50)).await;
                        }
                    }
                }
                (stored, failed)
            }));
        }
        let mut load = Load { stored: 0, failed: 0, hostile_held: held.len(), hostile_refused };
        for t in tasks {
            let (s, f) = t.await.map_err(|e| failed("an insert stream", e))?;
            load.stored += s;
            load.failed += f;
        }
        drop(held);
        Ok(load)
    })
}
