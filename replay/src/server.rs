//! One replay shard as a process role: tables declared by configuration, restored from checkpoints
//! at start, checkpointed periodically and at shutdown, served over gRPC with health and reflection.

use crate::config::{RateLimiterConfig, SamplerConfig, TableConfig};
use crate::error::{Error, Result};
use crate::service::{ReplayService, StreamLimits};
use genepi_proto::access::ServerOptions;
use genepi_proto::grpc::{Incoming, MAX_MESSAGE_BYTES, health_reporter, reflection, serve_router};
use genepi_proto::pb::replay_server::ReplayServer;
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

pub use crate::tables::{TableSet, check_checkpoint_dir};

/// Tables declared by one line of configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableSpec {
    /// The table's name; a name ending in `*` declares `count` tables with the star replaced by
    /// `0 … count − 1` (`agent-*` with count 10: `agent-0` … `agent-9`, the per-agent baseline).
    pub name: String,
    /// Tables a `*` name declares.
    pub count: Option<usize>,
    /// Items per table.
    pub capacity: usize,
    /// Floats per observation.
    pub observation_dim: usize,
    /// Floats per action.
    pub action_dim: usize,
    /// How items are drawn.
    pub sampler: SamplerConfig,
    /// Remove items after this many samples.
    pub max_times_sampled: Option<u32>,
    /// Minimum size and samples-per-insert ratio.
    pub rate_limiter: RateLimiterConfig,
}

impl TableSpec {
    /// This spec under another name: `name`, or `name:count` for a numbered pattern (`agent-*:10`).
    pub fn named(&self, pattern: &str) -> std::result::Result<TableSpec, String> {
        let (name, count) = match pattern.split_once(':') {
            Some((n, c)) => (n, Some(c.parse().map_err(|e| format!("{pattern:?}: bad count: {e}"))?)),
            None => (pattern, None),
        };
        Ok(TableSpec { name: name.to_owned(), count, ..self.clone() })
    }
}

impl Default for TableSpec {
    fn default() -> Self {
        let t = TableConfig::default();
        Self {
            name: t.name,
            count: None,
            capacity: t.capacity,
            observation_dim: t.observation_dim,
            action_dim: t.action_dim,
            sampler: t.sampler,
            max_times_sampled: t.max_times_sampled,
            rate_limiter: t.rate_limiter,
        }
    }
}

impl TableSpec {
    /// The table configs this line declares.
    pub fn expand(&self) -> Result<Vec<TableConfig>> {
        let one = |name: String| TableConfig {
            name,
            capacity: self.capacity,
            observation_dim: self.observation_dim,
            action_dim: self.action_dim,
            sampler: self.sampler.clone(),
            max_times_sampled: self.max_times_sampled,
            rate_limiter: self.rate_limiter.clone(),
        };
        match (self.name.strip_suffix('*'), self.count) {
            (Some(prefix), Some(n)) if n > 0 => Ok((0..n).map(|k| one(format!("{prefix}{k}"))).collect()),
            (Some(_), _) => Err(Error::config("tables.count", format!("{:?} needs a count of at least 1", self.name))),
            (None, Some(_)) => Err(Error::config("tables.count", format!("{:?} has no `*` to number", self.name))),
            (None, None) => Ok(vec![one(self.name.clone())]),
        }
    }
}

/// Settings of one replay shard.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayServerConfig {
    /// The tables.
    pub tables: Vec<TableSpec>,
    /// Where checkpoints live (`<dir>/<table>.replay`); none: no checkpoints.
    pub checkpoint_dir: Option<PathBuf>,
    /// Seconds between periodic checkpoints; 0 checkpoints only on request and at shutdown.
    pub checkpoint_interval_s: f64,
    /// How long one Insert call may wait on the rate limiter in all before it ends with
    /// DEADLINE_EXCEEDED (saying what it stored), ms; below the clients' call deadline (30 s), so that a
    /// limited call is answered rather than cut off. A call whose client sent a shorter deadline
    /// (`grpc-timeout`) is answered a tenth of that deadline before it ends (20–500 ms).
    pub insert_timeout_ms: u64,
    /// Largest message accepted or sent, bytes (larger ones get RESOURCE_EXHAUSTED).
    pub max_message_bytes: usize,
    /// Largest message accepted (an Insert batch, UpdatePriorities), bytes, when below
    /// `max_message_bytes`; larger ones get RESOURCE_EXHAUSTED.
    pub max_insert_message_bytes: usize,
    /// Insert streams read at once (each may hold one message while it is read); more are refused.
    pub max_insert_streams: usize,
    /// Seed of the samplers.
    pub seed: u64,
    /// Sample streams served at once; more get RESOURCE_EXHAUSTED.
    pub max_sample_streams: usize,
    /// Bytes one sample stream may buffer ahead of its caller (prefetch × batch).
    pub max_stream_bytes: usize,
    /// Memory the shard may plan for, MiB: every table full plus every sample stream's buffer must fit,
    /// or the shard refuses to start.
    pub memory_budget_mib: u64,
}

/// Default memory budget of a replay shard, MiB.
pub const DEFAULT_MEMORY_BUDGET_MIB: u64 = 4096;

impl Default for ReplayServerConfig {
    fn default() -> Self {
        Self {
            tables: vec![TableSpec::default()],
            checkpoint_dir: None,
            checkpoint_interval_s: 0.0,
            insert_timeout_ms: 10_000,
            max_message_bytes: MAX_MESSAGE_BYTES,
            max_insert_message_bytes: 1 << 20,
            max_insert_streams: StreamLimits::default().insert_streams,
            seed: 1,
            max_sample_streams: StreamLimits::default().sample_streams,
            max_stream_bytes: StreamLimits::default().stream_bytes,
            memory_budget_mib: DEFAULT_MEMORY_BUDGET_MIB,
        }
    }
}

impl ReplayServerConfig {
    /// Every table config, checked; names must be unique.
    pub fn table_configs(&self) -> Result<Vec<TableConfig>> {
        let mut all = Vec::new();
        for spec in &self.tables {
            all.extend(spec.expand()?);
        }
        if all.is_empty() {
            return Err(Error::config("tables", "declares no table"));
        }
        let mut seen = std::collections::BTreeSet::new();
        for t in &all {
            t.validate()?;
            if !seen.insert(t.name.clone()) {
                return Err(Error::config("tables.name", format!("{:?} is declared twice", t.name)));
            }
        }
        Ok(all)
    }

    /// Refuses settings that cannot serve.
    pub fn validate(&self) -> Result<()> {
        self.table_configs()?;
        if !(self.checkpoint_interval_s.is_finite() && self.checkpoint_interval_s >= 0.0) {
            return Err(Error::config("checkpoint_interval_s", "must be ≥ 0"));
        }
        if self.checkpoint_interval_s > 0.0 && self.checkpoint_dir.is_none() {
            return Err(Error::config("checkpoint_interval_s", "needs a checkpoint_dir"));
        }
        if self.max_message_bytes < 1024 {
            return Err(Error::config("max_message_bytes", "must be at least 1024"));
        }
        if self.max_insert_message_bytes < 1024 {
            return Err(Error::config("max_insert_message_bytes", "must be at least 1024"));
        }
        if self.max_insert_streams == 0 {
            return Err(Error::config("max_insert_streams", "must be at least 1"));
        }
        if self.max_sample_streams == 0 {
            return Err(Error::config("max_sample_streams", "must be at least 1"));
        }
        if self.max_stream_bytes < 1024 {
            return Err(Error::config("max_stream_bytes", "must be at least 1024"));
        }
        let needed = self.memory_bytes()?;
        let budget = self.memory_budget_mib.saturating_mul(1 << 20);
        if needed > budget {
            return Err(Error::config(
                "capacity",
                format!(
                    "the tables and sample-stream buffers need {} MiB ({needed} bytes), above the memory budget \
                     of {} MiB (--memory-budget-mib / memory_budget_mib): lower the capacity or raise the budget",
                    needed.div_ceil(1 << 20),
                    self.memory_budget_mib
                ),
            ));
        }
        Ok(())
    }

    /// Bytes the shard plans for: every table full, every sample stream's buffer full, and every insert
    /// stream read at once holding a message of the largest size.
    pub fn memory_bytes(&self) -> Result<u64> {
        let tables: u64 = self.table_configs()?.iter().map(TableConfig::memory_bytes).sum();
        let samples = (self.max_sample_streams as u64).saturating_mul(self.max_stream_bytes as u64);
        let message = self.max_insert_message_bytes.min(self.max_message_bytes) as u64;
        let inserts = (self.max_insert_streams as u64).saturating_mul(message);
        Ok(tables.saturating_add(samples).saturating_add(inserts))
    }

    /// The sample-stream bounds.
    pub fn stream_limits(&self) -> StreamLimits {
        StreamLimits {
            sample_streams: self.max_sample_streams,
            stream_bytes: self.max_stream_bytes,
            insert_streams: self.max_insert_streams,
        }
    }
}

impl TableSet {
    /// Builds the configured tables, restoring each from its checkpoint when one exists (a corrupt
    /// checkpoint is an error: the shard refuses to start rather than lose or half-load data).
    pub fn open(cfg: &ReplayServerConfig) -> Result<Self> {
        cfg.validate()?;
        Self::restore(cfg.table_configs()?, cfg.checkpoint_dir.clone(), cfg.seed)
    }
}

/// Serves `tables` on `incoming` (a TCP listener or an in-process transport) until `shutdown`
/// resolves: stops accepting, ends sample streams, closes the tables, and writes a final checkpoint
/// when checkpoints are configured.
pub async fn serve(
    cfg: &ReplayServerConfig,
    tables: Arc<TableSet>,
    opts: &ServerOptions,
    incoming: impl Into<Incoming>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<()> {
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let service = ReplayService::with_limits(
        tables.clone(),
        Duration::from_millis(cfg.insert_timeout_ms),
        stop_rx.clone(),
        cfg.stream_limits(),
    );
    let (max, max_in) = (cfg.max_message_bytes, cfg.max_insert_message_bytes.min(cfg.max_message_bytes));
    let (health, health_service) = health_reporter();
    health.set_serving::<ReplayServer<ReplayService>>().await;
    let reflection = reflection(&["genepi.v1.Replay"]).map_err(|e| Error::Internal(format!("reflection: {e}")))?;
    let periodic = (cfg.checkpoint_interval_s > 0.0).then(|| {
        let tables = tables.clone();
        let every = Duration::from_secs_f64(cfg.checkpoint_interval_s);
        let mut stop = stop_rx.clone();
        tokio::spawn(async move {
            loop {
                tokio::select! {
                    _ = tokio::time::sleep(every) => {}
                    _ = stop.changed() => break,
                }
                let t = tables.clone();
                match tokio::task::spawn_blocking(move || t.checkpoint()).await {
                    Ok(Ok((_, items))) => tracing::info!(items, "periodic checkpoint written"),
                    Ok(Err(e)) => tracing::error!(error = %e, "periodic checkpoint failed"),
                    Err(e) => tracing::error!(error = %e, "periodic checkpoint task failed"),
                }
            }
        })
    });
    let router = opts
        .builder()
        .map_err(|e| Error::config("tls", e))?
        .add_service(health_service)
        .add_service(reflection.0)
        .add_service(reflection.1)
        .add_service(ReplayServer::new(service).max_decoding_message_size(max_in).max_encoding_message_size(max));
    let closing = tables.clone();
    let server = serve_router(router, incoming.into(), async move {
        shutdown.await;
        // End the sample streams, and the inserts waiting on a rate limiter (they fail as unavailable,
        // and their clients keep the batches for another shard), so that the server can finish: tonic
        // waits for open calls.
        let _ = stop_tx.send(true);
        closing.close();
    });
    let result = server.await.map_err(|e| Error::Transport(e.to_string()));
    tables.close();
    if let Some(p) = periodic {
        p.abort();
    }
    if tables.checkpoints() {
        let t = tables.clone();
        match tokio::task::spawn_blocking(move || t.checkpoint()).await {
            Ok(Ok((paths, items))) => tracing::info!(items, files = paths.len(), "final checkpoint written"),
            Ok(Err(e)) => return Err(e),
            Err(e) => return Err(Error::Internal(format!("the final checkpoint's task: {e}"))),
        }
    }
    result
}

#[cfg(test)]
mod tests {
    use super::TableSpec;

    #[test]
    fn a_spec_is_renamed_by_a_name_or_a_numbered_pattern() {
        let base = TableSpec { capacity: 77, ..TableSpec::default() };
        let one = base.named("shared").unwrap();
        assert_eq!((one.name.as_str(), one.count, one.capacity), ("shared", None, 77));
        let many = base.named("agent-*:10").unwrap();
        assert_eq!((many.name.as_str(), many.count), ("agent-*", Some(10)));
        assert!(base.named("agent-*:ten").unwrap_err().contains("bad count"));
    }
}
