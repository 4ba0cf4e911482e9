//! The actor process's counters, live: the acting loop, the sender and the reporter write them, metrics
//! read them.

use genepi_proto::pb;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// What an actor did.
#[derive(Debug, Default)]
pub struct ActorStats {
    /// Agent decisions.
    pub decisions: AtomicU64,
    /// Of those, the ones whose action the safety envelope lowered.
    pub enveloped: AtomicU64,
    /// Transitions stored in replay.
    pub transitions_sent: AtomicU64,
    /// Transitions dropped while replay was unreachable.
    pub transitions_dropped: AtomicU64,
    /// Episode reports delivered.
    pub reports_sent: AtomicU64,
    /// Episode reports dropped while the learner was unreachable.
    pub reports_dropped: AtomicU64,
    /// Policy version it drives with.
    pub policy_version: AtomicU64,
    /// Training episodes finished.
    pub episodes: AtomicU64,
    /// When it last switched to newer parameters (milliseconds since the Unix epoch).
    pub parameters_unix_ms: AtomicU64,
    /// Transition batches waiting for replay.
    pub pending_batches: AtomicU64,
    /// Where its transitions went, for the run's accounting.
    pub account: Account,
}

/// Where the transitions of an actor life (one replay writer) went: generated, acknowledged as stored
/// per shard, or dropped with a reason ([`pb::WriterAccount`]). Everything generated is one of those,
/// or still queued.
#[derive(Debug, Default)]
pub struct Account {
    /// Transitions the actor made (put into its outbox).
    pub generated: AtomicU64,
    /// Acknowledged as stored, per shard (the replay client's shard index).
    stored: Mutex<Vec<u64>>,
    /// Dropped beyond the outbox's bound while no shard took batches.
    pub dropped_outbox: AtomicU64,
    /// Refused by a shard as bad input.
    pub dropped_refused: AtomicU64,
    /// Still queued when the actor stopped.
    pub dropped_shutdown: AtomicU64,
    /// In a call cut when the actor stopped (its shard may hold them).
    pub cut_at_shutdown: AtomicU64,
    /// The actor has stopped: the account is complete.
    pub complete: AtomicBool,
}

impl Account {
    /// Counts `rows` acknowledged by shard `shard`.
    pub fn stored(&self, shard: usize, rows: u64) {
        let mut v = self.stored.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
        if v.len() <= shard {
            v.resize(shard + 1, 0);
        }
        v[shard] += rows;
    }

    /// The account as the wire carries it, for writer `writer` whose shards are `shards` (addresses by
    /// index). Outcomes are read before `generated`, so that they never add up to more than it.
    pub fn to_proto(&self, writer: &str, shards: &[String]) -> pb::WriterAccount {
        let complete = self.complete.load(Ordering::Acquire);
        let stored = self.stored.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        let r = |c: &AtomicU64| c.load(Ordering::Acquire);
        let (dropped_outbox, dropped_refused) = (r(&self.dropped_outbox), r(&self.dropped_refused));
        let (dropped_shutdown, cut_at_shutdown) = (r(&self.dropped_shutdown), r(&self.cut_at_shutdown));
        pb::WriterAccount {
            writer: writer.to_owned(),
            generated: r(&self.generated),
            stored: stored
                .iter()
                .enumerate()
                .filter(|(_, n)| **n > 0)
                .map(|(i, &rows)| pb::ShardRows {
                    shard: shards.get(i).cloned().unwrap_or_else(|| format!("shard {i}")),
                    rows,
                })
                .collect(),
            dropped_outbox,
            dropped_refused,
            dropped_shutdown,
            cut_at_shutdown,
            r#final: complete,
        }
    }
}
