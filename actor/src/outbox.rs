//! The actor's outbox and sender: batches wait here between the acting thread and replay, each with
//! its number in this writer's sequence, so that every transition is stored once. A batch whose call
//! broke without an answer is pinned to that shard (which skips the rows it holds when it comes back);
//! the rest of a batch a shard stored in part may go to any shard; while replay is unreachable the
//! acting thread slows to a trickle (one batch per [`PARTITION_PAUSE`]) and only then are the oldest
//! batches dropped, and counted, beyond the bound.

use crate::stats::Account;
use genepi_proto::Transitions;
use genepi_replay::{Outgoing, Sent, ShardedClient};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// Transitions one `Insert` call carries at most.
pub const MAX_TRANSITIONS_PER_CALL: usize = 1024;

/// One queued batch.
#[derive(Debug, Clone, PartialEq)]
pub struct Queued {
    /// Its number in the writer's sequence.
    pub seq: u64,
    /// The policy (table) it belongs to.
    pub table: usize,
    /// Rows of it already stored (sent from here on).
    pub offset: u32,
    /// The rows still to store.
    pub batch: Transitions,
    /// The shard it must go to: one whose call broke without an answer may hold part of it.
    pub pin: Option<usize>,
}

/// The queue and its state.
#[derive(Debug, Default)]
pub struct OutState {
    /// Oldest first.
    pub queue: VecDeque<Queued>,
    /// The next sequence number.
    pub next_seq: u64,
    /// Whether replay takes batches: the last call reached a shard, or one that broke left another
    /// shard to try (while it does, a full queue waits instead of dropping).
    pub replay_ok: bool,
    /// Sequence numbers of the batches in the call being sent: never dropped (the shard may be
    /// storing them), settled by the call's outcome.
    pub in_flight: Vec<u64>,
}

/// One call's worth: a table, a shard (or any), and its batches.
#[derive(Debug, Clone, PartialEq)]
pub struct Call {
    /// The table.
    pub table: usize,
    /// The pinned shard, if any.
    pub pin: Option<usize>,
    /// The batches, oldest first.
    pub batches: Vec<Outgoing>,
}

impl OutState {
    /// Queues a batch with the next sequence number.
    pub fn push(&mut self, table: usize, batch: Transitions) {
        let seq = self.next_seq;
        self.next_seq += 1;
        self.queue.push_back(Queued { seq, table, offset: 0, batch, pin: None });
    }

    /// Drops the oldest batch not in flight, the oldest unpinned one if there is one (a pinned batch
    /// may already be stored on its shard); returns its transitions (`None`: every batch is in flight).
    pub fn drop_oldest(&mut self) -> Option<usize> {
        let idle = |q: &Queued| !self.in_flight.contains(&q.seq);
        let i =
            self.queue.iter().position(|q| q.pin.is_none() && idle(q)).or_else(|| self.queue.iter().position(idle))?;
        self.queue.remove(i).map(|q| q.batch.len())
    }

    /// Marks `call`'s batches as in flight.
    pub fn start(&mut self, call: &Call) {
        self.in_flight = call.batches.iter().map(|b| b.sequence).collect();
    }

    /// Transitions whose shard may hold them (in flight, or pinned after a call that broke without an
    /// answer), and those of the rest of the queue (no shard has them).
    pub fn split_transitions(&self) -> (u64, u64) {
        let (mut maybe, mut rest) = (0, 0);
        for q in &self.queue {
            let unknown = q.pin.is_some() || self.in_flight.contains(&q.seq);
            *(if unknown { &mut maybe } else { &mut rest }) += q.batch.len() as u64;
        }
        (maybe, rest)
    }

    /// Batches not pinned to a shard: what the bound counts. Pinned batches wait for their shard; they
    /// are at most one call's worth per broken call, and the sender makes one call at a time.
    pub fn unpinned(&self) -> usize {
        self.queue.iter().filter(|q| q.pin.is_none()).count()
    }

    /// The oldest sendable batch (unpinned, or pinned to a shard `available` says can take calls)
    /// with the later ones of the same table and pin, up to [`MAX_TRANSITIONS_PER_CALL`] transitions.
    pub fn next_call(&self, available: impl Fn(usize) -> bool) -> Option<Call> {
        let first = self.queue.iter().find(|q| q.pin.is_none_or(&available))?;
        let mut batches = Vec::new();
        let mut rows = 0;
        for q in self.queue.iter().filter(|q| q.table == first.table && q.pin == first.pin) {
            if !batches.is_empty() && rows + q.batch.len() > MAX_TRANSITIONS_PER_CALL {
                break;
            }
            rows += q.batch.len();
            batches.push(Outgoing { sequence: q.seq, offset: q.offset, batch: q.batch.clone() });
        }
        Some(Call { table: first.table, pin: first.pin, batches })
    }

    fn get_mut(&mut self, seq: u64) -> Option<&mut Queued> {
        self.queue.iter_mut().find(|q| q.seq == seq)
    }

    fn remove(&mut self, seqs: impl IntoIterator<Item = u64>) {
        for s in seqs {
            if let Some(i) = self.queue.iter().position(|q| q.seq == s) {
                self.queue.remove(i);
            }
        }
    }

    /// Takes the outcome of `call` into account (batches the acting side dropped meanwhile are
    /// skipped). Returns the transitions stored and those dropped as refused.
    pub fn settle(&mut self, call: &Call, sent: &Sent) -> (u64, u64) {
        self.in_flight.clear();
        let seqs: Vec<u64> = call.batches.iter().map(|b| b.sequence).collect();
        let rows = |n: usize| call.batches[..n].iter().map(|b| b.batch.len() as u64).sum::<u64>();
        match *sent {
            Sent::Stored { .. } => {
                self.remove(seqs);
                (rows(call.batches.len()), 0)
            }
            Sent::Partial { batches, rows: part, retry, .. } => {
                let batches = batches.min(call.batches.len());
                self.remove(seqs[..batches].iter().copied());
                let mut dropped = 0;
                if let Some(&next) = seqs.get(batches) {
                    if retry {
                        if let Some(q) = self.get_mut(next) {
                            let part = part.min(q.batch.len());
                            q.batch.drop_front(part);
                            q.offset += part as u32;
                            q.pin = None;
                            if q.batch.is_empty() {
                                self.remove([next]);
                            }
                        }
                    } else {
                        dropped = call.batches[batches].batch.len() as u64;
                        self.remove([next]);
                    }
                }
                (rows(batches) + part as u64, dropped)
            }
            Sent::Unknown { shard, .. } => {
                for s in seqs {
                    if let Some(q) = self.get_mut(s) {
                        q.pin = Some(shard);
                    }
                }
                (0, 0)
            }
            Sent::NotSent { .. } => (0, 0),
        }
    }

    /// Transitions queued.
    pub fn transitions(&self) -> u64 {
        self.queue.iter().map(|q| q.batch.len() as u64).sum()
    }
}

/// While replay is unreachable and the outbox is full, a new batch waits this long for room (or for
/// replay to come back) before the oldest is dropped for it: a cut-off actor acts at a trickle (one
/// batch per pause, a fraction of a core) instead of driving flat out and dropping all it makes.
pub const PARTITION_PAUSE: Duration = Duration::from_secs(1);

/// Batches between the acting thread and the sender task.
#[derive(Debug)]
pub struct Outbox {
    state: Mutex<OutState>,
    /// How long a full outbox waits for an unreachable replay before it drops ([`PARTITION_PAUSE`]).
    partition_pause: Duration,
    /// Signalled when the queue shrinks.
    pub space: Condvar,
    /// Signalled when a batch is queued.
    pub ready: tokio::sync::Notify,
}

impl Default for Outbox {
    fn default() -> Self {
        Self::new()
    }
}

impl Outbox {
    /// An empty outbox.
    pub fn new() -> Self {
        Self::with_partition_pause(PARTITION_PAUSE)
    }

    /// An empty outbox whose full queue waits `pause` for an unreachable replay before it drops.
    pub fn with_partition_pause(pause: Duration) -> Self {
        Self {
            state: Mutex::new(OutState { replay_ok: true, ..Default::default() }),
            partition_pause: pause,
            space: Condvar::new(),
            ready: tokio::sync::Notify::new(),
        }
    }

    /// The state, locked.
    pub fn lock(&self) -> MutexGuard<'_, OutState> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Queues `batch` of policy (table) `table` for the sender, keeping at most `max_unpinned`
    /// unpinned batches: while replay takes batches (and `stopped` is false) a full queue waits for
    /// room, so that replay's rate limiter sets the acting pace; while replay is unreachable it waits up
    /// to the partition pause for room or for replay to come back, and only then are the oldest
    /// dropped ([`OutState::drop_oldest`]). Once `stopped` it neither waits nor drops (the sender's
    /// flush sends what is queued). Returns the transitions dropped and the batches queued now.
    pub fn put(&self, table: usize, batch: Transitions, max_unpinned: usize, stopped: &AtomicBool) -> (u64, usize) {
        let mut st = self.lock();
        let give_up = Instant::now() + self.partition_pause;
        // Back-pressure while replay takes batches; a pause while it does not ...
        while st.unpinned() >= max_unpinned && !stopped.load(Ordering::Acquire) {
            let wait = if st.replay_ok {
                Duration::from_millis(100)
            } else {
                let left = give_up.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                left.min(Duration::from_millis(100))
            };
            st = self.space.wait_timeout(st, wait).unwrap_or_else(PoisonError::into_inner).0;
        }
        // ... and a bounded buffer, oldest dropped, while it stays unreachable. Stopping, nothing is
        // dropped: the acting side has made its last batches, and the sender's flush sends them.
        let mut dropped = 0;
        while st.unpinned() >= max_unpinned
            && !stopped.load(Ordering::Acquire)
            && let Some(n) = st.drop_oldest()
        {
            dropped += n as u64;
        }
        st.push(table, batch);
        let queued = st.queue.len();
        drop(st);
        self.ready.notify_one();
        (dropped, queued)
    }
}

/// Whether some shard is not in backoff.
fn any_available(replay: &ShardedClient) -> bool {
    replay.shards().iter().any(|s| s.available())
}

/// The sender's counters.
#[derive(Debug)]
pub struct SenderStats<'a> {
    /// Transitions stored.
    pub sent: &'a AtomicU64,
    /// Transitions dropped (refused).
    pub dropped: &'a AtomicU64,
    /// Batches queued, after each call.
    pub pending: &'a AtomicU64,
    /// The writer's account (stored per shard, refused, the call in flight).
    pub account: &'a Account,
}

/// A stopping actor's calls: each gets this long, and the shard answers within it with what it stored
/// (a rate limiter that no learner's samples will open again, as at the end of a run, cannot hold the
/// flush).
pub const FLUSH_CALL_TIMEOUT: Duration = Duration::from_secs(1);

/// Sends the outbox's batches as `writer`; once `stop` turns true it flushes: it sends what is queued
/// while every call stores everything (each call within [`FLUSH_CALL_TIMEOUT`]) and returns at the first
/// that does not, or when the queue is empty. `table_name` names each policy's table.
pub async fn send_loop(
    outbox: &Outbox,
    replay: &ShardedClient,
    writer: &str,
    table_name: impl Fn(usize) -> String,
    stats: SenderStats<'_>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let mut backoff = genepi_proto::Backoff::default();
    loop {
        let call = {
            let mut st = outbox.lock();
            let call = st.next_call(|i| replay.shards().get(i).is_some_and(|s| s.available()));
            if let Some(c) = &call {
                st.start(c);
            }
            call
        };
        let Some(call) = call else {
            tokio::select! {
                _ = outbox.ready.notified() => continue,
                _ = tokio::time::sleep(Duration::from_millis(50)) => continue,
                _ = stop.wait_for(|s| *s) => return,
            }
        };
        let flushing = *stop.borrow();
        let table = table_name(call.table);
        let sent = if flushing {
            replay.send_within(&table, writer, &call.batches, call.pin, FLUSH_CALL_TIMEOUT).await
        } else {
            // A stop while a call waits (on a rate limiter that no sample may open again, say) gives
            // the call FLUSH_CALL_TIMEOUT more; then it is cut, its batches left in flight (counted as
            // cut: the shard may hold them).
            let call_out = replay.send(&table, writer, &call.batches, call.pin);
            tokio::pin!(call_out);
            let answered = tokio::select! {
                s = &mut call_out => Some(s),
                _ = stop.wait_for(|s| *s) => None,
            };
            match answered {
                Some(s) => s,
                None => match tokio::time::timeout(FLUSH_CALL_TIMEOUT, &mut call_out).await {
                    Ok(s) => s,
                    Err(_) => return,
                },
            }
        };
        let (stored, dropped) = {
            let mut st = outbox.lock();
            let r = st.settle(&call, &sent);
            if let Sent::Stored { shard } | Sent::Partial { shard, .. } = sent {
                stats.account.stored(shard, r.0);
            }
            stats.account.dropped_refused.fetch_add(r.1, Ordering::Relaxed);
            // A shard that failed is in backoff now; while another is not, replay still takes batches
            // (an unpinned call that found none tried them all).
            st.replay_ok = match &sent {
                Sent::Stored { .. } | Sent::Partial { .. } => true,
                Sent::NotSent { .. } | Sent::Unknown { .. } => any_available(replay),
            };
            stats.pending.store(st.queue.len() as u64, Ordering::Relaxed);
            r
        };
        outbox.space.notify_all();
        stats.sent.fetch_add(stored, Ordering::Relaxed);
        stats.dropped.fetch_add(dropped, Ordering::Relaxed);
        let wait = match &sent {
            Sent::Stored { .. } => {
                backoff.reset();
                continue;
            }
            // Flushing, a shard that did not take everything ends the flush (what is left is counted).
            Sent::Partial { retry: true, .. } | Sent::Unknown { .. } | Sent::NotSent { .. } if flushing => return,
            Sent::Partial { retry: false, error, .. } => {
                tracing::error!(%error, transitions = dropped, "replay refused a batch; dropping it");
                continue;
            }
            // The failed shard is in backoff: the next call goes to another one at once (so that
            // batches pinned to a shard that is down never hold up the rest); only when none is left
            // does the sender wait.
            Sent::Unknown { .. } | Sent::NotSent { .. } if any_available(replay) => continue,
            Sent::Partial { error, .. } | Sent::Unknown { error, .. } | Sent::NotSent { error } => {
                let wait = backoff.next_wait();
                tracing::debug!(%error, ?wait, "replay did not take every batch; holding the rest");
                wait
            }
        };
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = stop.wait_for(|s| *s) => return,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use genepi_proto::transitions::TransitionRef;
    use genepi_replay::Error;

    fn batch(n: usize, first: u32) -> Transitions {
        let mut t = Transitions::with_capacity(2, 1, n);
        for i in 0..n as u32 {
            let o = [i as f32, 0.0];
            let r = TransitionRef {
                observation: &o,
                action: &[0.0],
                reward: 0.0,
                discount: 0.9,
                next_observation: &o,
                agent_id: first + i,
                policy_version: 1,
            };
            t.push(r).unwrap();
        }
        t
    }

    fn queue(sizes: &[(usize, usize)]) -> OutState {
        let mut st = OutState::default();
        for &(k, n) in sizes {
            let seq = st.next_seq;
            st.push(k, batch(n, seq as u32 * 1000));
        }
        st
    }

    #[test]
    fn one_call_per_table_and_only_stored_batches_leave() {
        let mut st = queue(&[(0, 600), (0, 400), (0, 100), (1, 10), (0, 5)]);
        // 600 + 400 fit in one call of at most 1,024; the third batch would not.
        let call = st.next_call(|_| true).unwrap();
        let seqs: Vec<u64> = call.batches.iter().map(|b| b.sequence).collect();
        assert_eq!((call.table, seqs.as_slice()), (0, &[0, 1][..]));
        // The acting side dropped the oldest batch meanwhile: settling leaves the rest.
        st.drop_oldest();
        assert_eq!(st.settle(&call, &Sent::Stored { shard: 0 }), (1000, 0));
        let left: Vec<u64> = st.queue.iter().map(|q| q.seq).collect();
        assert_eq!(left, [2, 3, 4]);
        let call = st.next_call(|_| true).unwrap();
        assert_eq!(call.batches.len(), 2, "batches 2 and 4 of table 0; table 1's waits");
    }

    #[test]
    fn the_bound_counts_unpinned_batches_and_drops_them_first() {
        let mut st = queue(&[(0, 10), (0, 10), (0, 10)]);
        st.queue[0].pin = Some(1);
        assert_eq!(st.unpinned(), 2);
        assert_eq!(st.drop_oldest(), Some(10));
        let left: Vec<(u64, Option<usize>)> = st.queue.iter().map(|q| (q.seq, q.pin)).collect();
        assert_eq!(left, [(0, Some(1)), (2, None)], "the pinned batch may be stored already: kept");
        st.drop_oldest();
        assert_eq!(st.drop_oldest(), Some(10), "only pinned ones left: the oldest goes");
        assert!(st.queue.is_empty());
    }

    #[test]
    fn put_waits_while_replay_takes_batches_and_drops_the_oldest_while_it_does_not() {
        let outbox = Outbox::with_partition_pause(Duration::from_millis(200));
        let stopped = AtomicBool::new(false);
        assert_eq!(outbox.put(0, batch(5, 0), 2, &stopped), (0, 1));
        assert_eq!(outbox.put(0, batch(6, 100), 2, &stopped), (0, 2));
        // Full, replay unreachable: after the partition pause (not before) the oldest goes.
        outbox.lock().replay_ok = false;
        let started = std::time::Instant::now();
        assert_eq!(outbox.put(1, batch(7, 200), 2, &stopped), (5, 2));
        assert!(started.elapsed() >= Duration::from_millis(200), "{:?}", started.elapsed());
        // Full, replay reachable: it waits until the sender makes room.
        outbox.lock().replay_ok = true;
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(Duration::from_millis(50));
                outbox.lock().queue.pop_front();
                outbox.space.notify_all();
            });
            assert_eq!(outbox.put(0, batch(8, 300), 2, &stopped), (0, 2));
        });
        let left: Vec<usize> = outbox.lock().queue.iter().map(|q| q.batch.len()).collect();
        assert_eq!(left, [7, 8]);
        // Full, replay unreachable, and back within the pause: nothing is dropped.
        outbox.lock().replay_ok = false;
        std::thread::scope(|s| {
            s.spawn(|| {
                std::thread::sleep(Duration::from_millis(50));
                let mut st = outbox.lock();
                st.replay_ok = true;
                st.queue.pop_front();
                drop(st);
                outbox.space.notify_all();
            });
            assert_eq!(outbox.put(0, batch(4, 500), 2, &stopped), (0, 2));
        });
        let left: Vec<usize> = outbox.lock().queue.iter().map(|q| q.batch.len()).collect();
        assert_eq!(left, [8, 4]);
        // Stopping: no more waiting, and nothing dropped (the last batches go to the sender's flush).
        stopped.store(true, Ordering::Release);
        assert_eq!(outbox.put(0, batch(9, 400), 2, &stopped), (0, 3));
        // In flight: never dropped.
        let mut st = outbox.lock();
        let call = st.next_call(|_| true).unwrap();
        st.start(&call);
        assert_eq!(st.split_transitions(), (8 + 4 + 9, 0), "one call: all three batches of table 0");
        assert_eq!(st.drop_oldest(), None, "every batch is in flight");
    }

    #[test]
    fn a_partial_insert_resends_only_the_rest_and_a_broken_call_pins_to_its_shard() {
        let mut st = queue(&[(0, 10), (0, 10), (0, 10)]);
        let call = st.next_call(|_| true).unwrap();
        let partial = Sent::Partial {
            shard: 1,
            batches: 1,
            rows: 4,
            retry: true,
            error: Error::Unavailable("rate limiter".into()),
        };
        assert_eq!(st.settle(&call, &partial), (14, 0));
        let q = &st.queue[0];
        assert_eq!((q.seq, q.offset, q.batch.len(), q.batch.agent_id[0], q.pin), (1, 4, 6, 1004, None));
        // The next call broke without an answer: pinned to shard 2, which is in backoff now.
        let call = st.next_call(|_| true).unwrap();
        assert_eq!(call.batches[0].offset, 4);
        st.settle(&call, &Sent::Unknown { shard: 2, error: Error::Unavailable("reset".into()) });
        assert!(st.queue.iter().all(|q| q.pin == Some(2)));
        assert!(st.next_call(|i| i != 2).is_none(), "pinned batches wait for their shard");
        assert_eq!(st.next_call(|_| true).unwrap().pin, Some(2));
        // A refused batch is dropped, the ones after it stay.
        let call = st.next_call(|_| true).unwrap();
        let refused =
            Sent::Partial { shard: 2, batches: 0, rows: 0, retry: false, error: Error::invalid("reward", "NaN") };
        assert_eq!(st.settle(&call, &refused), (0, 6));
        assert_eq!(st.queue.len(), 1);
    }
}
