//! `genepi bench replay`: transitions inserted and batches of 64 sampled per second, in-process and
//! over loopback gRPC with one shard (100-byte transitions: 11 + 1 + 1 + 1 + 11 floats, ids).

use crate::commands::bench::random_batch;
use crate::table::Table as TextTable;
use anyhow::Result;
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
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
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
            serve(&cfg, tables, listener, async {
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
