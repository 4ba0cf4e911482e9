//! The sharded client of actors and learners: inserts spread over S shards, samples merged from all
//! of them. A shard that fails is skipped, retried with exponential backoff and logged; the others
//! carry on.

use crate::error::{Error, Result};
use crate::status::{accepted, is_transport, may_resend, never_sent, status_to_error};
use crate::store::SampledBatch;
use genepi_proto::access::{AuthChannel, ClientOptions, Peer};
use genepi_proto::grpc::MAX_MESSAGE_BYTES;
use genepi_proto::pb::replay_client::ReplayClient;
use genepi_proto::transitions::SampleInfo;
use genepi_proto::{Transitions, pb};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};
use tokio::sync::mpsc;
use tonic::transport::Channel;

/// Retry and timeout settings.
#[derive(Debug, Clone, PartialEq)]
pub struct ClientConfig {
    /// Deadline of one Insert or UpdatePriorities call.
    pub rpc_timeout: Duration,
    /// First wait before retrying a failed shard; doubles per failure.
    pub backoff_min: Duration,
    /// Longest wait between retries.
    pub backoff_max: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            rpc_timeout: Duration::from_secs(30),
            backoff_min: Duration::from_millis(100),
            backoff_max: Duration::from_secs(5),
        }
    }
}

/// The wait between retries, shared with every genepi client (it lives in `genepi_proto`).
pub use genepi_proto::Backoff;

#[derive(Debug)]
struct Health {
    backoff: Backoff,
    retry_at: Option<Instant>,
}

/// One shard: its address, a channel that reconnects by itself, and its failure state.
#[derive(Debug)]
pub struct Shard {
    addr: String,
    client: ReplayClient<AuthChannel>,
    health: Mutex<Health>,
}

/// One batch of a writer's stream, to send or resend: rows from `offset` of its batch `sequence`.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// The batch's number in the writer's sequence.
    pub sequence: u64,
    /// Index of `batch`'s first row in the batch as first sent.
    pub offset: u32,
    /// The rows still to store.
    pub batch: Transitions,
}

/// What [`ShardedClient::send`] did, from the writer's view.
#[derive(Debug)]
pub enum Sent {
    /// `shard` stored every batch.
    Stored {
        /// The shard.
        shard: usize,
    },
    /// `shard` answered: it stored the first `batches` batches whole and the first `rows` rows of the
    /// next, nothing after. With `retry` (its rate limiter ran out of time, or it is closing) the rest
    /// may go to any shard; without, the next batch was refused and resending it is pointless.
    Partial {
        /// The shard.
        shard: usize,
        /// Batches stored whole.
        batches: usize,
        /// Rows of the next batch stored.
        rows: usize,
        /// Whether the rest may be sent again.
        retry: bool,
        /// Why it stopped.
        error: Error,
    },
    /// The call to `shard` broke without an answer: the shard may hold any part of it. Resend to the
    /// same shard only (it skips what it holds); elsewhere, rows could be stored twice.
    Unknown {
        /// The shard.
        shard: usize,
        /// What broke.
        error: Error,
    },
    /// No shard was reached (every one in backoff or refusing connections): nothing was stored.
    NotSent {
        /// Why.
        error: Error,
    },
}

impl Shard {
    fn new(addr: String, peer: Peer, cfg: &ClientConfig) -> Self {
        let client = ReplayClient::new(peer.auth_channel())
            .max_decoding_message_size(MAX_MESSAGE_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
        let health = Health { backoff: Backoff::new(cfg.backoff_min, cfg.backoff_max), retry_at: None };
        Self { addr, client, health: Mutex::new(health) }
    }

    /// Its address.
    pub fn addr(&self) -> &str {
        &self.addr
    }

    fn health(&self) -> std::sync::MutexGuard<'_, Health> {
        self.health.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Not in a backoff period.
    pub fn available(&self) -> bool {
        self.health().retry_at.is_none_or(|t| Instant::now() >= t)
    }

    fn failed(&self, what: &str, err: &tonic::Status) {
        let mut h = self.health();
        let wait = h.backoff.next_wait();
        h.retry_at = Some(Instant::now() + wait);
        let failures = h.backoff.failures();
        if failures == 1 {
            tracing::warn!(shard = %self.addr, %what, code = ?err.code(), error = %err.message(), "replay shard failed; skipping it");
        } else {
            tracing::debug!(shard = %self.addr, failures, ?wait, "replay shard still failing");
        }
    }

    fn succeeded(&self) {
        let mut h = self.health();
        if h.backoff.failures() > 0 {
            tracing::info!(shard = %self.addr, after_failures = h.backoff.failures(), "replay shard is back");
        }
        h.backoff.reset();
        h.retry_at = None;
    }
}

/// A client over every replay shard of a run.
#[derive(Debug, Clone)]
pub struct ShardedClient {
    shards: Arc<Vec<Shard>>,
    next: Arc<AtomicUsize>,
    cfg: ClientConfig,
}

impl ShardedClient {
    /// Lazy channels to `addrs` (`http://host:port`, or `https://` with a CA in `opts`), carrying the
    /// token of `opts`; nothing connects until the first call.
    pub fn connect_lazy(addrs: &[String], cfg: ClientConfig, opts: &ClientOptions) -> Result<Self> {
        if addrs.is_empty() {
            return Err(Error::config("replay", "needs at least one shard address"));
        }
        let mut shards = Vec::new();
        for a in addrs {
            shards.push(Shard::new(a.clone(), opts.peer(a).map_err(|e| Error::config("replay", e))?, &cfg));
        }
        Ok(Self::from_shards(shards, cfg))
    }

    /// A client over channels made elsewhere (in-process connectors), named for logs, without a token.
    pub fn from_channels(channels: Vec<(String, Channel)>, cfg: ClientConfig) -> Self {
        Self::from_shards(channels.into_iter().map(|(a, c)| Shard::new(a, Peer::open(c), &cfg)).collect(), cfg)
    }

    /// A client over peers made elsewhere.
    pub fn from_peers(peers: Vec<(String, Peer)>, cfg: ClientConfig) -> Self {
        Self::from_shards(peers.into_iter().map(|(a, p)| Shard::new(a, p, &cfg)).collect(), cfg)
    }

    fn from_shards(shards: Vec<Shard>, cfg: ClientConfig) -> Self {
        Self { shards: Arc::new(shards), next: Arc::new(AtomicUsize::new(0)), cfg }
    }

    /// The shards.
    pub fn shards(&self) -> &[Shard] {
        &self.shards
    }

    /// Inserts `batch` into `table` on one shard, round-robin, skipping shards in backoff and moving
    /// on when one cannot be reached. Returns the shard that stored it. Bad input is returned at once
    /// (no other shard would take it); `Unavailable` means no shard stored it whole. Without a writer id
    /// a resend may store rows twice: writers that resend use [`ShardedClient::send`].
    pub async fn insert(&self, table: &str, batch: &Transitions) -> Result<usize> {
        let out = [Outgoing { sequence: 0, offset: 0, batch: batch.clone() }];
        match self.send(table, "", &out, None).await {
            Sent::Stored { shard } => Ok(shard),
            Sent::Partial { error, .. } | Sent::Unknown { error, .. } | Sent::NotSent { error } => Err(error),
        }
    }

    /// Sends a writer's batches (in order, one message each) to one shard: `pin`, or round-robin over
    /// the shards not in backoff, moving on while a shard cannot be reached at all. Each message names
    /// `writer`, its sequence number and offset, so a shard stores each row once however often it is
    /// resent there. What the outcome says of the rows decides where the rest may go: see [`Sent`].
    pub async fn send(&self, table: &str, writer: &str, batches: &[Outgoing], pin: Option<usize>) -> Sent {
        self.send_within(table, writer, batches, pin, self.cfg.rpc_timeout).await
    }

    /// [`ShardedClient::send`] with a deadline of its own for each shard's call: the shard answers
    /// before it with what it stored (a rate limiter holds the call no longer), as a `Partial` outcome.
    pub async fn send_within(
        &self,
        table: &str,
        writer: &str,
        batches: &[Outgoing],
        pin: Option<usize>,
        timeout: Duration,
    ) -> Sent {
        let n = self.shards.len();
        let msgs: Vec<pb::TransitionBatch> = batches
            .iter()
            .map(|b| {
                let mut m = b.batch.to_proto(table);
                if !writer.is_empty() {
                    (m.writer, m.sequence, m.offset) = (writer.to_owned(), b.sequence, b.offset);
                }
                m
            })
            .collect();
        let order: Vec<usize> = match pin {
            Some(i) => vec![i],
            None => {
                let start = self.next.fetch_add(1, Ordering::Relaxed);
                (0..n).map(|k| (start + k) % n).collect()
            }
        };
        let mut last = None;
        for i in order {
            let Some(shard) = self.shards.get(i) else {
                return Sent::NotSent { error: Error::invalid("shard", format!("no shard {i}")) };
            };
            if !shard.available() {
                continue;
            }
            let mut client = shard.client.clone();
            let mut req = tonic::Request::new(tokio_stream::iter(msgs.clone()));
            req.set_timeout(timeout);
            let status = match client.insert(req).await {
                Ok(_) => {
                    shard.succeeded();
                    return Sent::Stored { shard: i };
                }
                Err(s) => s,
            };
            if let Some((batches, rows)) = accepted(&status) {
                // The shard answered: exactly these rows are stored. A rate limiter's timeout or a
                // closing shard is no fault of the shard's transport.
                let retry = may_resend(&status);
                if status.code() == tonic::Code::Unavailable {
                    shard.failed("insert", &status);
                }
                return Sent::Partial { shard: i, batches, rows, retry, error: status_to_error(status) };
            }
            if !is_transport(&status) {
                return Sent::Partial { shard: i, batches: 0, rows: 0, retry: false, error: status_to_error(status) };
            }
            shard.failed("insert", &status);
            if !never_sent(&status) {
                return Sent::Unknown { shard: i, error: Error::Unavailable(status.message().into()) };
            }
            last = Some(status);
        }
        Sent::NotSent {
            error: Error::Unavailable(match last {
                Some(s) => format!("no shard could be reached, last: {}", s.message()),
                None => "every shard is in backoff".into(),
            }),
        }
    }

    /// Sets priorities on the shard that sampled the keys.
    pub async fn update_priorities(&self, shard: usize, table: &str, keys: &[u64], priorities: &[f64]) -> Result<u64> {
        let s = self.shards.get(shard).ok_or_else(|| Error::invalid("shard", format!("no shard {shard}")))?;
        let mut client = s.client.clone();
        let mut req = tonic::Request::new(pb::UpdatePrioritiesRequest {
            table: table.into(),
            key: keys.to_vec(),
            priority: priorities.to_vec(),
        });
        req.set_timeout(self.cfg.rpc_timeout);
        match client.update_priorities(req).await {
            Ok(r) => Ok(r.into_inner().updated),
            Err(st) if is_transport(&st) => {
                s.failed("update_priorities", &st);
                Err(Error::Unavailable(st.message().into()))
            }
            Err(st) => Err(status_to_error(st)),
        }
    }

    /// `Info` of every shard (an error for the unreachable ones).
    pub async fn info(&self) -> Vec<(String, std::result::Result<pb::InfoResponse, tonic::Status>)> {
        // Every shard at once, each within 2 s: one that is down or cut off (whose connection attempt
        // would take the endpoint's connect timeout) delays the answer by at most that.
        let limit = Duration::from_secs(2);
        let asks: Vec<_> = self
            .shards
            .iter()
            .map(|s| {
                let mut client = s.client.clone();
                let addr = s.addr.clone();
                tokio::spawn(async move {
                    let mut req = tonic::Request::new(pb::InfoRequest {});
                    req.set_timeout(limit);
                    let r = match tokio::time::timeout(limit, client.info(req)).await {
                        Ok(r) => r.map(tonic::Response::into_inner),
                        Err(_) => Err(tonic::Status::deadline_exceeded(format!("{addr}: no answer within 2 s"))),
                    };
                    (addr, r)
                })
            })
            .collect();
        let mut out = Vec::with_capacity(asks.len());
        for (ask, s) in asks.into_iter().zip(self.shards.iter()) {
            out.push(ask.await.unwrap_or_else(|e| (s.addr.clone(), Err(tonic::Status::internal(e.to_string())))));
        }
        out
    }

    /// Streams batches of `table` from every shard into one queue of `prefetch` batches; each shard's
    /// stream is reopened with backoff when it fails. Dropping the sampler stops it.
    pub fn sampler(&self, table: &str, batch_size: usize, prefetch: usize) -> ShardedSampler {
        let (tx, rx) = mpsc::channel(prefetch.max(1));
        let tasks = (0..self.shards.len())
            .map(|i| {
                let (client, tx, table) = (self.clone(), tx.clone(), table.to_owned());
                tokio::spawn(async move { client.sample_shard(i, table, batch_size as u32, tx).await })
            })
            .collect();
        ShardedSampler { rx, tasks }
    }

    async fn sample_shard(&self, i: usize, table: String, batch_size: u32, tx: mpsc::Sender<(usize, SampledBatch)>) {
        let shard = &self.shards[i];
        loop {
            if tx.is_closed() {
                return;
            }
            if shard.available() {
                let mut client = shard.client.clone();
                let req =
                    pb::SampleRequest { table: table.clone(), batch_size, num_batches: 0, timeout_ms: 0, prefetch: 2 };
                match client.sample(req).await {
                    Ok(resp) => {
                        let mut stream = resp.into_inner();
                        loop {
                            match stream.message().await {
                                Ok(Some(m)) => {
                                    shard.succeeded();
                                    let batch = match SampleInfo::split(m) {
                                        Ok((transitions, info)) => SampledBatch {
                                            transitions,
                                            keys: info.key,
                                            probabilities: info.probability,
                                            weights: info.weight,
                                        },
                                        Err(e) => {
                                            tracing::error!(shard = %shard.addr, error = %e, "malformed sampled batch");
                                            break;
                                        }
                                    };
                                    if tx.send((i, batch)).await.is_err() {
                                        return;
                                    }
                                }
                                Ok(None) => {
                                    shard.failed("sample", &tonic::Status::unavailable("the stream ended"));
                                    break;
                                }
                                Err(s) => {
                                    shard.failed("sample", &s);
                                    break;
                                }
                            }
                        }
                    }
                    Err(s) => shard.failed("sample", &s),
                }
            }
            let wait =
                shard.health().retry_at.map_or(self.cfg.backoff_min, |t| t.saturating_duration_since(Instant::now()));
            tokio::select! {
                _ = tokio::time::sleep(wait.max(Duration::from_millis(10))) => {}
                _ = tx.closed() => return,
            }
        }
    }
}

/// Merged sample streams of every shard.
#[derive(Debug)]
pub struct ShardedSampler {
    rx: mpsc::Receiver<(usize, SampledBatch)>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl ShardedSampler {
    /// Handles that stop its tasks (and so end a blocked [`ShardedSampler::next_blocking`]).
    pub fn abort_handles(&self) -> Vec<tokio::task::AbortHandle> {
        self.tasks.iter().map(|t| t.abort_handle()).collect()
    }

    /// The next batch if one is ready now.
    pub fn try_next(&mut self) -> Option<(usize, SampledBatch)> {
        self.rx.try_recv().ok()
    }

    /// The next batch, blocking the calling (non-runtime) thread; `None` once stopped.
    pub fn next_blocking_forever(&mut self) -> Option<(usize, SampledBatch)> {
        self.rx.blocking_recv()
    }

    /// The next batch and the shard it came from; `None` once stopped.
    pub async fn next(&mut self) -> Option<(usize, SampledBatch)> {
        self.rx.recv().await
    }

    /// The next batch, waiting at most `timeout`, for threads outside the runtime.
    pub fn next_blocking(&mut self, timeout: Duration) -> Option<(usize, SampledBatch)> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.rx.try_recv() {
                Ok(b) => return Some(b),
                Err(mpsc::error::TryRecvError::Disconnected) => return None,
                Err(mpsc::error::TryRecvError::Empty) if Instant::now() >= deadline => return None,
                Err(mpsc::error::TryRecvError::Empty) => std::thread::sleep(Duration::from_micros(200)),
            }
        }
    }
}

impl Drop for ShardedSampler {
    fn drop(&mut self) {
        for t in &self.tasks {
            t.abort();
        }
    }
}
