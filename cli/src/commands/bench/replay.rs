//! `genepi bench replay`: transitions inserted and batches of 64 sampled per second, in-process and
//! over loopback gRPC with one shard (100-byte transitions: 11 + 1 + 1 + 1 + 11 floats, ids).
//! `genepi bench policy`: the policy service's throughput and latency on loopback.

use crate::table::Table as TextTable;
use anyhow::Result;
use genepi_learner::random_batch;
use genepi_proto::pb;
use genepi_proto::pb::replay_client::ReplayClient;
use genepi_replay::{
    RateLimiterConfig, ReplayServerConfig, SampledBatch, Table, TableConfig, TableSet, TableSpec, serve,
};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn table_config() -> TableConfig {
    TableConfig { capacity: 1_000_000, rate_limiter: RateLimiterConfig::min_size(1), ..Default::default() }
}

/// Runs the replay benchmark.
pub fn run(seconds: f64) -> Result<()> {
    let dur = Duration::from_secs_f64(seconds);
    let mut t = TextTable::new(["path", "operation", "rate"]);
    // In-process.
    let table = Table::new(table_config(), 1)?;
    for b in [256usize, 1024] {
        let batch = random_batch(b, 3);
        let (start, mut n) = (Instant::now(), 0u64);
        while start.elapsed() < dur {
            table.insert(&batch, None)?;
            n += b as u64;
        }
        t.row([
            "in-process Table".to_owned(),
            format!("insert, batches of {b}"),
            format!("{:.2} M transitions/s", n as f64 / start.elapsed().as_secs_f64() / 1e6),
        ]);
    }
    let mut out = SampledBatch::default();
    let (start, mut n) = (Instant::now(), 0u64);
    while start.elapsed() < dur {
        table.sample_into(64, &mut out, None)?;
        n += 1;
    }
    t.row([
        "in-process Table".to_owned(),
        "sample, batches of 64".to_owned(),
        format!("{:.0} k batches/s", n as f64 / start.elapsed().as_secs_f64() / 1e3),
    ]);

    // One shard over loopback gRPC, in this process.
    let rt = genepi_run::runtime::build("genepi-io")?;
    rt.block_on(async {
        let cfg = ReplayServerConfig {
            tables: vec![TableSpec {
                capacity: 1_000_000,
                rate_limiter: RateLimiterConfig::min_size(1),
                ..Default::default()
            }],
            ..Default::default()
        };
        let tables = Arc::new(TableSet::open(&cfg)?);
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = format!("http://{}", listener.local_addr()?);
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(async move {
            serve(&cfg, tables, &Default::default(), listener, async {
                let _ = stopped.await;
            })
            .await
        });
        let mut client = loop {
            if let Ok(c) = ReplayClient::connect(addr.clone()).await {
                break c.max_decoding_message_size(64 << 20).max_encoding_message_size(64 << 20);
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        for b in [256usize, 1024] {
            let msg = random_batch(b, 4).to_proto("shared");
            // Streamed: one Insert call carrying many batches (how a long-lived writer sends).
            let (start, mut n) = (Instant::now(), 0u64);
            while start.elapsed() < dur {
                let batches: Vec<pb::TransitionBatch> = (0..64).map(|_| msg.clone()).collect();
                let s = client.insert(tokio_stream::iter(batches)).await?.into_inner();
                n += s.transitions;
            }
            t.row([
                "gRPC, 1 shard".to_owned(),
                format!("insert, batches of {b}, streamed"),
                format!("{:.2} M transitions/s", n as f64 / start.elapsed().as_secs_f64() / 1e6),
            ]);
            // One call per batch (what the sharded client does, for an exact receipt per batch).
            let (start, mut n) = (Instant::now(), 0u64);
            while start.elapsed() < dur {
                let s = client.insert(tokio_stream::once(msg.clone())).await?.into_inner();
                n += s.transitions;
            }
            t.row([
                "gRPC, 1 shard".to_owned(),
                format!("insert, batches of {b}, one call each"),
                format!("{:.2} M transitions/s", n as f64 / start.elapsed().as_secs_f64() / 1e6),
            ]);
        }
        let req =
            pb::SampleRequest { table: "shared".into(), batch_size: 64, num_batches: 0, timeout_ms: 0, prefetch: 16 };
        let mut stream = client.sample(req).await?.into_inner();
        for _ in 0..100 {
            stream.message().await?;
        }
        let (start, mut n) = (Instant::now(), 0u64);
        while start.elapsed() < dur {
            stream.message().await?;
            n += 1;
        }
        t.row([
            "gRPC, 1 shard".to_owned(),
            "sample stream, batches of 64".to_owned(),
            format!("{:.1} k batches/s", n as f64 / start.elapsed().as_secs_f64() / 1e3),
        ]);
        drop(stream);
        let _ = stop.send(());
        server.await??;
        anyhow::Ok(())
    })?;
    print!("{}", t.render());
    Ok(())
}

/// Runs the policy-service benchmark: an untrained shared policy served on 127.0.0.1 in this process.
pub fn policy(seconds: f64, clients: usize) -> Result<()> {
    use genepi_policy::service::{PolicyService, serve as serve_policy};
    use genepi_proto::pb::policy_client::PolicyClient;
    let dur = Duration::from_secs_f64(seconds);
    let set = genepi_policy::PolicySet::init(
        &Default::default(),
        genepi_policy::Sharing::Shared,
        1,
        1,
        &candle_core::Device::Cpu,
    )?;
    let rt = genepi_run::runtime::build("genepi-io")?;
    let mut t = TextTable::new(["measurement", "value"]);
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
        let addr = format!("http://{}", listener.local_addr()?);
        tokio::spawn(async move {
            serve_policy(PolicyService::fixed(set), &Default::default(), listener, std::future::pending()).await
        });
        let connect = || async {
            loop {
                if let Ok(c) = PolicyClient::connect(addr.clone()).await {
                    break c;
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        };
        let driver = |k: usize| pb::DriverState {
            speed: 25.0 + (k % 10) as f32,
            desired_speed: 36.0,
            risk_threshold: 1.5,
            zone_speeds: vec![30.0, 31.0],
            leaders: vec![
                pb::Leader { gap: 20.0 + k as f32 % 30.0, speed: 28.0 },
                pb::Leader { gap: 40.0, speed: 30.0 },
            ],
            speed_limit: None,
        };
        // Latency of single-driver calls, one at a time.
        let mut c = connect().await;
        let one = pb::ActRequest { drivers: vec![driver(1)] };
        for _ in 0..200 {
            c.act(one.clone()).await?;
        }
        let mut lat = Vec::new();
        let start = Instant::now();
        while start.elapsed() < dur {
            let t0 = Instant::now();
            c.act(one.clone()).await?;
            lat.push(t0.elapsed().as_secs_f64() * 1e6);
        }
        lat.sort_by(|a, b| a.total_cmp(b));
        let q = |p: f64| lat[((lat.len() as f64 * p) as usize).min(lat.len() - 1)];
        t.row(["single-driver Act, p50".to_owned(), format!("{:.0} µs", q(0.5))]);
        t.row(["single-driver Act, p99".to_owned(), format!("{:.0} µs", q(0.99))]);
        t.row([
            "single-driver Act, calls/s (one client)".to_owned(),
            format!("{:.0}", lat.len() as f64 / dur.as_secs_f64()),
        ]);
        // Throughput with batches of 100 drivers from several clients.
        let batch = pb::ActRequest { drivers: (0..100).map(driver).collect() };
        let mut tasks = Vec::new();
        for _ in 0..clients {
            let (mut c, b) = (connect().await, batch.clone());
            tasks.push(tokio::spawn(async move {
                let (start, mut n) = (Instant::now(), 0u64);
                while start.elapsed() < dur {
                    n += c.act(b.clone()).await.map(|r| r.into_inner().acceleration.len() as u64).unwrap_or(0);
                }
                n as f64 / start.elapsed().as_secs_f64()
            }));
        }
        let mut total = 0.0;
        for task in tasks {
            total += task.await?;
        }
        t.row([format!("actions/s, batches of 100, {clients} clients"), format!("{total:.0}")]);
        anyhow::Ok(())
    })?;
    print!("{}", t.render());
    Ok(())
}

/// Loads a running shard: `streams` long-lived insert streams (batches of 16 from distinct writers, each
/// paced by the shard's answers), beside `hostile` sample streams with the largest prefetch allowed that
/// are never read. Prints the transitions stored, the refusals, and what the hostile streams got.
pub fn load(target: &str, streams: usize, hostile: usize, seconds: f64, table: &str) -> Result<()> {
    let rt = genepi_run::runtime::build("genepi-io")?;
    rt.block_on(async {
        let connect = || async {
            let channel = tonic::transport::Endpoint::from_shared(target.to_owned())?.connect().await?;
            anyhow::Ok(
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
        let mut refused_hostile = 0;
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
                Err(_) => refused_hostile += 1,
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
        let (mut stored, mut failed) = (0u64, 0u64);
        for t in tasks {
            let (s, f) = t.await?;
            stored += s;
            failed += f;
        }
        drop(held);
        let mut out = TextTable::new(["measurement", "value"]);
        out.row(["insert streams".to_owned(), streams.to_string()]);
        out.row(["transitions stored".to_owned(), stored.to_string()]);
        out.row(["transitions/s".to_owned(), format!("{:.0}", stored as f64 / seconds)]);
        out.row(["insert calls refused or failed".to_owned(), failed.to_string()]);
        out.row(["hostile sample streams held open".to_owned(), (hostile - refused_hostile).to_string()]);
        out.row(["hostile sample streams refused".to_owned(), refused_hostile.to_string()]);
        print!("{}", out.render());
        anyhow::Ok(())
    })
}
