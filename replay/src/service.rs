//! The `Replay` gRPC service over a [`TableSet`].

use crate::error::Error;
use crate::store::{SampledBatch, TableInfo};
use crate::tables::TableSet;
use crate::writers::Mark;
use genepi_proto::Transitions;
use genepi_proto::pb;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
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
    limits: StreamLimits,
    streams: Arc<AtomicUsize>,
    inserts: Arc<tokio::sync::Semaphore>,
}

/// Bounds on what streams may hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamLimits {
    /// Sample streams served at once.
    pub sample_streams: usize,
    /// Bytes one sample stream may buffer ahead of its caller.
    pub stream_bytes: usize,
    /// Insert streams read at once; more are refused (RESOURCE_EXHAUSTED, nothing stored).
    pub insert_streams: usize,
}

impl Default for StreamLimits {
    fn default() -> Self {
        Self { sample_streams: 64, stream_bytes: 16 << 20, insert_streams: 1024 }
    }
}

impl ReplayService {
    /// A service over `tables`; sample streams end when `stop` turns true.
    pub fn new(tables: Arc<TableSet>, insert_timeout: Duration, stop: watch::Receiver<bool>) -> Self {
        Self::with_limits(tables, insert_timeout, stop, StreamLimits::default())
    }

    /// A service with explicit stream bounds.
    pub fn with_limits(
        tables: Arc<TableSet>,
        insert_timeout: Duration,
        stop: watch::Receiver<bool>,
        limits: StreamLimits,
    ) -> Self {
        let inserts = Arc::new(tokio::sync::Semaphore::new(limits.insert_streams.max(1)));
        Self { tables, insert_timeout, stop, limits, streams: Arc::new(AtomicUsize::new(0)), inserts }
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
        duplicates: i.duplicates,
        observation_dim: i.config.observation_dim as u32,
        action_dim: i.config.action_dim as u32,
        writers: i
            .writers
            .iter()
            .map(|(writer, rows)| pb::WriterRows { writer: writer.clone(), rows: *rows })
            .collect(),
        crash_restores: i.crash_restores,
    }
}

/// Metadata key: whole messages of the call stored before the failure.
pub const ACCEPTED_BATCHES: &str = "genepi-accepted-batches";
/// Metadata key: transitions of the call stored before the failure (whole messages and partial rows).
pub const ACCEPTED_TRANSITIONS: &str = "genepi-accepted-transitions";
/// Metadata key: rows of the failing message, from its first, that the shard holds.
pub const PARTIAL_ROWS: &str = "genepi-partial-rows";
/// Metadata key, set on a RESOURCE_EXHAUSTED refusal that a later call may not meet (a busy shard),
/// unlike an oversized message.
pub const RETRYABLE: &str = "genepi-retryable";

/// Adds exactly what of the stream is stored, in the message and in metadata ([`ACCEPTED_BATCHES`],
/// [`PARTIAL_ROWS`], [`ACCEPTED_TRANSITIONS`]): a client resends only the rest.
/// The deadline a request carries in its `grpc-timeout` header (the gRPC over HTTP/2 spec: up to 8 digits
/// and a unit, `H`, `M`, `S`, `m`, `u` or `n`); `None` without one or for one that is not well formed.
pub fn request_timeout(metadata: &tonic::metadata::MetadataMap) -> Option<Duration> {
    let text = metadata.get("grpc-timeout")?.to_str().ok()?;
    let split = text.len().checked_sub(1)?;
    let (digits, unit) = text.split_at(split);
    if digits.is_empty() || digits.len() > 8 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// How long a call may wait on the rate limiter: the shard's own limit, or less when the client's
/// deadline is nearer, leaving a tenth of it (20 ms to 500 ms) for the answer to travel back.
pub fn answer_within(own: Duration, client: Option<Duration>) -> Duration {
    let Some(client) = client else { return own };
    let margin = (client / 10).clamp(Duration::from_millis(20), Duration::from_millis(500));
    own.min(client.saturating_sub(margin))
}

fn with_accepted(status: Status, batches: u64, transitions: u64, partial: usize) -> Status {
    let status = genepi_proto::grpc::read_error(status);
    let mut s = Status::new(
        status.code(),
        format!(
            "{}; stored from this call: {batches} whole batches and {partial} rows of the next ({} transitions)",
            status.message(),
            transitions + partial as u64
        ),
    );
    let md = s.metadata_mut();
    md.insert(ACCEPTED_BATCHES, batches.into());
    md.insert(PARTIAL_ROWS, (partial as u64).into());
    md.insert(ACCEPTED_TRANSITIONS, (transitions + partial as u64).into());
    s
}

/// Largest `prefetch` a Sample stream may ask for.
pub const MAX_PREFETCH: usize = 64;

/// Counts a shard's open sample streams; dropping it frees the place.
#[derive(Debug)]
struct StreamSlot(Arc<AtomicUsize>);

impl Drop for StreamSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::AcqRel);
    }
}

#[tonic::async_trait]
impl pb::replay_server::Replay for ReplayService {
    async fn insert(
        &self,
        request: Request<Streaming<pb::TransitionBatch>>,
    ) -> Result<Response<pb::InsertSummary>, Status> {
        // Only so many insert streams are read at once (each may hold a message of up to the decoding
        // limit while it is read); one more is refused, not queued: a queued stream's data would hold the
        // connection's flow-control window and stall the streams being read. It stored nothing.
        let Ok(_permit) = self.inserts.clone().try_acquire_owned() else {
            let s = Status::resource_exhausted(format!(
                "this shard already reads {} insert streams (max_insert_streams)",
                self.limits.insert_streams
            ));
            let mut s = with_accepted(s, 0, 0, 0);
            s.metadata_mut().insert(RETRYABLE, "1".parse().expect("ascii"));
            return Err(s);
        };
        // The rate limiter may hold the whole call this long (not each batch): the answer, with exactly
        // what was stored, reaches the client before its own deadline, which would say nothing. A client
        // that sent a shorter deadline (`grpc-timeout`) is answered before that one.
        let wait = answer_within(self.insert_timeout, request_timeout(request.metadata()));
        let deadline = tokio::time::Instant::now() + wait;
        let mut stream = request.into_inner();
        let (mut batches, mut transitions) = (0u64, 0u64);
        loop {
            let msg = match stream.message().await {
                Ok(Some(m)) => m,
                Ok(None) => break,
                Err(s) => return Err(with_accepted(s, batches, transitions, 0)),
            };
            let fail = |e: Error, partial| with_accepted(e.into(), batches, transitions, partial);
            let table = self.tables.get(&msg.table).map_err(|e| fail(e, 0))?.clone();
            let (writer, sequence, offset) = (msg.writer.clone(), msg.sequence, msg.offset);
            let mark = match Mark::of(&writer, sequence, offset) {
                Ok(m) => m,
                Err(e) => {
                    table.count_rejected();
                    return Err(fail(e, 0));
                }
            };
            let batch = match Transitions::try_from(msg) {
                Ok(b) => b,
                Err(e) => {
                    table.count_rejected();
                    return Err(fail(e.into(), 0));
                }
            };
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            match table.insert_marked_async(&batch, mark, Some(left)).await {
                Ok(_) => {
                    batches += 1;
                    transitions += batch.len() as u64;
                }
                Err(e) => return Err(fail(e.error, e.held)),
            }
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
        table.check_sample(req.batch_size as usize, &mut SampledBatch::default())?;
        let prefetch = if req.prefetch == 0 { DEFAULT_PREFETCH } else { req.prefetch as usize };
        if prefetch > MAX_PREFETCH {
            return Err(Status::resource_exhausted(format!(
                "prefetch {prefetch} is above the limit of {MAX_PREFETCH}"
            )));
        }
        // Batches waiting in the stream's queue, plus the one being sent.
        let buffered = (prefetch + 1).saturating_mul(bytes);
        if buffered > self.limits.stream_bytes {
            return Err(Status::resource_exhausted(format!(
                "prefetch {prefetch} of batch_size {} buffers ~{buffered} bytes, above this shard's {} byte stream \
                 buffer (max_stream_bytes): ask for a smaller prefetch or batch",
                req.batch_size, self.limits.stream_bytes
            )));
        }
        let open = self.streams.fetch_add(1, Ordering::AcqRel) + 1;
        let slot = StreamSlot(self.streams.clone());
        if open > self.limits.sample_streams {
            return Err(Status::resource_exhausted(format!(
                "this shard already serves {} sample streams (max_sample_streams)",
                self.limits.sample_streams
            )));
        }
        let timeout = (req.timeout_ms > 0).then(|| Duration::from_millis(req.timeout_ms as u64));
        let (tx, rx) = mpsc::channel(prefetch);
        let mut stop = self.stop.clone();
        tokio::spawn(async move {
            let _slot = slot;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_client_deadline_is_read_and_answered_before() {
        let mut md = tonic::metadata::MetadataMap::new();
        assert_eq!(request_timeout(&md), None);
        for (text, d) in [
            ("3S", Duration::from_secs(3)),
            ("2999m", Duration::from_millis(2999)),
            ("1M", Duration::from_secs(60)),
            ("1H", Duration::from_secs(3600)),
            ("5000u", Duration::from_millis(5)),
            ("7n", Duration::from_nanos(7)),
        ] {
            md.insert("grpc-timeout", text.parse().unwrap());
            assert_eq!(request_timeout(&md), Some(d), "{text}");
        }
        for bad in ["", "S", "3s", "123456789S", "-1S", "1.5S"] {
            md.insert("grpc-timeout", bad.parse().unwrap());
            assert_eq!(request_timeout(&md), None, "{bad:?}");
        }
        let own = Duration::from_secs(10);
        assert_eq!(answer_within(own, None), own);
        assert_eq!(answer_within(own, Some(Duration::from_secs(30))), own);
        assert_eq!(answer_within(own, Some(Duration::from_secs(3))), Duration::from_millis(2700));
        assert_eq!(answer_within(own, Some(Duration::from_millis(100))), Duration::from_millis(80));
        assert_eq!(answer_within(own, Some(Duration::from_millis(10))), Duration::ZERO);
    }
}
