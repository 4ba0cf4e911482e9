//! The `Replay` gRPC service over a [`TableSet`].

use crate::error::Error;
use crate::server::TableSet;
use crate::table::{SampledBatch, TableInfo};
use genepi_proto::Transitions;
use genepi_proto::pb;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

/// Batches a Sample stream keeps ready by default.
pub const DEFAULT_PREFETCH: usize = 4;

/// The service: a plain struct over the shard's tables.
#[derive(Debug, Clone)]
pub struct ReplayService {
    tables: Arc<TableSet>,
    insert_timeout: Duration,
    stop: watch::Receiver<bool>,
}

impl ReplayService {
    /// A service over `tables`; sample streams end when `stop` turns true.
    pub fn new(tables: Arc<TableSet>, insert_timeout: Duration, stop: watch::Receiver<bool>) -> Self {
        Self { tables, insert_timeout, stop }
    }
}

/// The wire form of a sampled batch of `table`.
pub fn sampled_to_proto(b: &SampledBatch, table: &str) -> pb::TransitionBatch {
    let mut m = b.transitions.to_proto(table);
    m.key = b.keys.clone();
    m.probability = b.probabilities.clone();
    m.weight = b.weights.clone();
    m
}

/// The wire form of a table's state.
pub fn info_to_proto(i: &TableInfo) -> pb::TableInfo {
    let l = &i.limiter;
    let cfg = l.config();
    pb::TableInfo {
        name: i.config.name.clone(),
        capacity: i.config.capacity as u64,
        size: i.size as u64,
        inserted: i.inserted,
        sampled: i.sampled,
        removed: i.removed,
        sampler: i.config.sampler.name().to_owned(),
        rate_limiter: Some(pb::RateLimiterInfo {
            min_size_to_sample: cfg.min_size_to_sample,
            samples_per_insert: cfg.samples_per_insert.unwrap_or(0.0),
            min_diff: l.min_diff(),
            max_diff: l.max_diff(),
            diff: l.diff(),
            insert_waits: l.insert_waits,
            sample_waits: l.sample_waits,
        }),
        rejected_batches: i.rejected_batches,
        observation_dim: i.config.observation_dim as u32,
        action_dim: i.config.action_dim as u32,
    }
}

/// Adds how much of the stream was stored before the failure, in the message and in metadata
/// (`genepi-accepted-batches`, `genepi-accepted-transitions`).
fn with_accepted(status: Status, batches: u64, transitions: u64) -> Status {
    let code = match status.code() {
        // tonic reports an oversized message as OUT_OF_RANGE.
        tonic::Code::OutOfRange if status.message().contains("too large") => tonic::Code::ResourceExhausted,
        c => c,
    };
    let mut s = Status::new(
        code,
        format!(
            "{}; the {batches} batches ({transitions} transitions) accepted before it in this call are stored",
            status.message()
        ),
    );
    let md = s.metadata_mut();
    md.insert("genepi-accepted-batches", batches.into());
    md.insert("genepi-accepted-transitions", transitions.into());
    s
}

#[tonic::async_trait]
impl pb::replay_server::Replay for ReplayService {
    async fn insert(
        &self,
        request: Request<Streaming<pb::TransitionBatch>>,
    ) -> Result<Response<pb::InsertSummary>, Status> {
        let mut stream = request.into_inner();
        let (mut batches, mut transitions) = (0u64, 0u64);
        loop {
            let msg = match stream.message().await {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(s) => return Err(with_accepted(s, batches, transitions)),
            };
            let fail = |e: Error| with_accepted(e.into(), batches, transitions);
            let table = self.tables.get(&msg.table).map_err(fail)?.clone();
            let batch = match Transitions::try_from(msg) {
                Ok(b) => b,
                Err(e) => {
                    table.count_rejected();
                    return Err(fail(e.into()));
                }
            };
            let n = table.insert_async(&batch, Some(self.insert_timeout)).await.map_err(fail)?;
            batches += 1;
            transitions += n as u64;
        }
        Ok(Response::new(pb::InsertSummary { batches, transitions }))
    }

    type SampleStream = ReceiverStream<Result<pb::TransitionBatch, Status>>;

    async fn sample(&self, request: Request<pb::SampleRequest>) -> Result<Response<Self::SampleStream>, Status> {
        let req = request.into_inner();
        let table = self.tables.get(&req.table).map_err(Status::from)?.clone();
        if req.batch_size == 0 {
            return Err(Error::invalid("batch_size", "must be at least 1").into());
        }
        let cfg = table.info().config;
        let bytes = req.batch_size as usize * (4 * (2 * cfg.observation_dim + cfg.action_dim) + 40);
        if bytes > genepi_proto::grpc::MAX_MESSAGE_BYTES {
            return Err(Status::resource_exhausted(format!(
                "batch_size {} makes messages of ~{bytes} bytes, above the {} byte limit",
                req.batch_size,
                genepi_proto::grpc::MAX_MESSAGE_BYTES
            )));
        }
        let prefetch = if req.prefetch == 0 { DEFAULT_PREFETCH } else { req.prefetch as usize };
        let timeout = (req.timeout_ms > 0).then(|| Duration::from_millis(req.timeout_ms as u64));
        let (tx, rx) = mpsc::channel(prefetch);
        let mut stop = self.stop.clone();
        tokio::spawn(async move {
            let mut out = SampledBatch::default();
            let mut sent = 0u64;
            while req.num_batches == 0 || sent < req.num_batches {
                if *stop.borrow() {
                    break;
                }
                let r = tokio::select! {
                    r = table.sample_async(req.batch_size as usize, &mut out, timeout) => r,
                    _ = stop.changed() => break,
                    _ = tx.closed() => break,
                };
                let msg = match r {
                    Ok(()) => Ok(sampled_to_proto(&out, &req.table)),
                    Err(Error::Closed(_)) => break,
                    Err(e) => Err(Status::from(e)),
                };
                let failed = msg.is_err();
                if tx.send(msg).await.is_err() || failed {
                    break;
                }
                sent += 1;
            }
        });
        Ok(Response::new(ReceiverStream::new(rx)))
    }

    async fn update_priorities(
        &self,
        request: Request<pb::UpdatePrioritiesRequest>,
    ) -> Result<Response<pb::UpdatePrioritiesResponse>, Status> {
        let req = request.into_inner();
        let table = self.tables.get(&req.table)?;
        let updated = table.update_priorities(&req.key, &req.priority)?;
        Ok(Response::new(pb::UpdatePrioritiesResponse { updated: updated as u64 }))
    }

    async fn info(&self, _request: Request<pb::InfoRequest>) -> Result<Response<pb::InfoResponse>, Status> {
        let tables = self.tables.iter().map(|t| info_to_proto(&t.info())).collect();
        Ok(Response::new(pb::InfoResponse { tables }))
    }

    async fn checkpoint(
        &self,
        _request: Request<pb::CheckpointRequest>,
    ) -> Result<Response<pb::CheckpointResponse>, Status> {
        if !self.tables.checkpoints() {
            return Err(Status::failed_precondition("this shard has no checkpoint_dir configured"));
        }
        let tables = self.tables.clone();
        let (paths, items) = tokio::task::spawn_blocking(move || tables.checkpoint())
            .await
            .map_err(|e| Status::internal(e.to_string()))??;
        Ok(Response::new(pb::CheckpointResponse {
            paths: paths.iter().map(|p| p.display().to_string()).collect(),
            items,
        }))
    }
}
