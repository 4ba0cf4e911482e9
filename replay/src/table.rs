//! [`Table`]: a [`Store`] behind a lock, and the protocol of its waiting calls: inserts and samples that
//! the Reverb-style rate limiter holds wait on a condition variable (blocking calls) or are retried on
//! a notification (`*_async` calls), both by one rule ([`Waiting`]). Usable in-process from threads and
//! from async tasks at once.

use crate::config::{SamplerConfig, TableConfig};
use crate::error::{Error, Result};
use crate::store::{SampledBatch, Store, TableInfo};
use crate::writers::Mark;
use genepi_proto::Transitions;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// What one marked insert did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inserted {
    /// Rows stored by this call.
    pub stored: usize,
    /// Rows the table already held from the same writer and batch, skipped.
    pub duplicates: usize,
}

/// A refused or unfinished insert, with the rows of the batch the table holds (a resend starts there).
#[derive(Debug)]
pub struct InsertError {
    /// Why the insert ended.
    pub error: Error,
    /// Rows of the batch, from its first, that the table holds.
    pub held: usize,
}

/// A replay table shared between threads and tasks.
#[derive(Debug)]
pub struct Table {
    name: String,
    core: Mutex<Store>,
    changed: Condvar,
    changed_async: tokio::sync::Notify,
}

/// Normalises raw importance weights to a batch maximum of 1.
fn normalise(weights: &mut [f32]) {
    let max = weights.iter().copied().fold(0.0f32, f32::max);
    if max > 0.0 && max.is_finite() {
        for w in weights {
            *w /= max;
        }
    }
}

/// Which of the limiter's wait counters a held call counts in.
#[derive(Debug, Clone, Copy)]
enum Op {
    Insert,
    Sample,
}

impl Op {
    fn name(self) -> &'static str {
        match self {
            Op::Insert => "insert",
            Op::Sample => "sample",
        }
    }
}

/// What a waiting call does when its time runs out before it is done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Expiry {
    /// It fails with [`Error::Timeout`]; the limiter held it, so it counts as a wait even when its time
    /// was up at the first look.
    Fail,
    /// It returns what it did (a poll: zero timeouts are common); it counts as a wait only if it waits.
    Return,
}

/// The one rule of every waiting call, blocking or async: after an attempt that did not finish it, a
/// closed table ends the call, the first wait is counted in the limiter, and a call out of time ends.
#[derive(Debug)]
struct Waiting {
    op: Op,
    expiry: Expiry,
    start: Instant,
    waited: bool,
}

/// What a waiting call does after an attempt that did not finish it.
enum Turn {
    Closed,
    Expired,
    Wait,
}

/// How a waiting call ended.
enum Ended<'a, T> {
    /// Its attempt finished it.
    Done(T),
    /// The table was closed first.
    Closed,
    /// Its time ran out first, after the duration given; the lock is still held (the limiter's state
    /// goes into the error).
    Expired(MutexGuard<'a, Store>, Duration),
}

impl Waiting {
    fn new(op: Op, expiry: Expiry) -> Self {
        Self { op, expiry, start: Instant::now(), waited: false }
    }

    fn turn(&mut self, core: &mut Store, expired: bool) -> Turn {
        if core.closed {
            return Turn::Closed;
        }
        if !self.waited && (self.expiry == Expiry::Fail || !expired) {
            match self.op {
                Op::Insert => core.limiter.insert_waits += 1,
                Op::Sample => core.limiter.sample_waits += 1,
            }
            self.waited = true;
        }
        if expired { Turn::Expired } else { Turn::Wait }
    }
}

impl Table {
    /// An empty table; `seed` drives its sampler.
    pub fn new(cfg: TableConfig, seed: u64) -> Result<Self> {
        cfg.validate()?;
        Ok(Self::from_core(Store::new(cfg, ChaCha8Rng::seed_from_u64(seed))))
    }

    pub(crate) fn from_core(core: Store) -> Self {
        Table {
            name: core.cfg.name.clone(),
            core: Mutex::new(core),
            changed: Condvar::new(),
            changed_async: tokio::sync::Notify::new(),
        }
    }

    pub(crate) fn lock(&self) -> MutexGuard<'_, Store> {
        self.core.lock().unwrap_or_else(PoisonError::into_inner)
    }

    fn wake(&self) {
        self.changed.notify_all();
        self.changed_async.notify_waiters();
    }

    /// The table's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Items held now.
    pub fn size(&self) -> usize {
        self.lock().size
    }

    /// A snapshot of sizes, counters and limiter state.
    pub fn info(&self) -> TableInfo {
        self.lock().info()
    }

    /// Counts a batch refused before it reached the table (malformed on the wire).
    pub fn count_rejected(&self) {
        self.lock().rejected += 1;
    }

    /// Ends every waiting and future call with [`Error::Closed`].
    pub fn close(&self) {
        self.lock().closed = true;
        self.wake();
    }

    fn timeout(&self, op: Op, core: &Store, waited: Duration, done: usize, wanted: usize) -> Error {
        let (op, table, state) = (op.name(), self.name.clone(), core.limiter.describe(core.size));
        Error::Timeout { op, table, waited, state, done, wanted }
    }

    /// Inserts rows `done..` of `batch` that the limiter admits now, waking waiters if any went in;
    /// returns the first row not inserted.
    fn insert_admitted(&self, core: &mut Store, batch: &Transitions, done: usize) -> usize {
        let next = core.insert_some(batch, done);
        if next > done {
            self.wake();
        }
        next
    }

    /// Draws a whole batch of `batch_size` into `out` if the limiter admits all of it now.
    fn sample_whole(&self, core: &mut Store, batch_size: usize, out: &mut SampledBatch) -> bool {
        if !(core.size > 0 && core.limiter.can_sample_n(core.size, batch_size)) {
            return false;
        }
        core.sample_some(out, batch_size);
        self.wake();
        normalise(&mut out.weights);
        true
    }

    /// The wait loop of every blocking call: `attempt` does, under the lock, what the limiter allows
    /// and says when the call is done; until then the call waits for a change (see [`Waiting`]).
    fn wait_blocking<'a, T>(
        &'a self,
        mut core: MutexGuard<'a, Store>,
        mut waiting: Waiting,
        timeout: Option<Duration>,
        mut attempt: impl FnMut(&mut Store) -> Option<T>,
    ) -> Ended<'a, T> {
        loop {
            if let Some(t) = attempt(&mut core) {
                return Ended::Done(t);
            }
            let left = timeout.map(|t| t.saturating_sub(waiting.start.elapsed()));
            match waiting.turn(&mut core, left.is_some_and(|l| l.is_zero())) {
                Turn::Closed => return Ended::Closed,
                Turn::Expired => return Ended::Expired(core, waiting.start.elapsed()),
                Turn::Wait => {}
            }
            core = match left {
                None => self.changed.wait(core).unwrap_or_else(PoisonError::into_inner),
                Some(left) => self.changed.wait_timeout(core, left).unwrap_or_else(PoisonError::into_inner).0,
            };
        }
    }

    /// [`Table::wait_blocking`] for async callers: waits on the table's notifier, registered before each
    /// attempt so that no change between the attempt and the wait is missed, and never blocks the
    /// executor.
    async fn wait_async<T>(
        &self,
        mut waiting: Waiting,
        timeout: Option<Duration>,
        mut attempt: impl FnMut(&mut Store) -> Option<T>,
    ) -> Ended<'_, T> {
        let deadline = timeout.map(|t| tokio::time::Instant::now() + t);
        loop {
            let notified = self.changed_async.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            {
                let mut core = self.lock();
                if let Some(t) = attempt(&mut core) {
                    return Ended::Done(t);
                }
                let expired = deadline.is_some_and(|d| tokio::time::Instant::now() >= d);
                match waiting.turn(&mut core, expired) {
                    Turn::Closed => return Ended::Closed,
                    Turn::Expired => return Ended::Expired(core, waiting.start.elapsed()),
                    Turn::Wait => {}
                }
            }
            match deadline {
                None => notified.await,
                Some(d) => {
                    let _ = tokio::time::timeout_at(d, notified).await;
                }
            }
        }
    }

    /// Inserts every row of `batch`, waiting on the rate limiter as needed (at most `timeout`; `None`
    /// waits until the table closes). A batch with a wrong dimension, length or value is refused whole
    /// before anything is stored. Returns the rows inserted.
    pub fn insert(&self, batch: &Transitions, timeout: Option<Duration>) -> Result<usize> {
        let waiting = Waiting::new(Op::Insert, Expiry::Fail);
        let mut core = self.lock();
        core.check(batch)?;
        let mut done = 0;
        let ended = self.wait_blocking(core, waiting, timeout, |core| {
            done = self.insert_admitted(core, batch, done);
            (done == batch.len()).then_some(done)
        });
        match ended {
            Ended::Done(n) => Ok(n),
            Ended::Closed => Err(Error::Closed(self.name.clone())),
            Ended::Expired(core, waited) => Err(self.timeout(Op::Insert, &core, waited, done, batch.len())),
        }
    }

    /// Draws `batch_size` items into `out` (cleared first, allocations kept), waiting on the rate
    /// limiter as needed (at most `timeout`).
    pub fn sample_into(&self, batch_size: usize, out: &mut SampledBatch, timeout: Option<Duration>) -> Result<()> {
        let waiting = Waiting::new(Op::Sample, Expiry::Fail);
        let core = self.lock();
        out.clear(core.cfg.observation_dim, core.cfg.action_dim);
        if batch_size == 0 {
            return Err(Error::invalid("batch_size", "must be at least 1"));
        }
        let ended = self.wait_blocking(core, waiting, timeout, |core| {
            let before = out.len();
            core.sample_some(out, batch_size);
            if out.len() > before {
                self.wake();
            }
            (out.len() == batch_size).then(|| normalise(&mut out.weights))
        });
        match ended {
            Ended::Done(()) => Ok(()),
            Ended::Closed => Err(Error::Closed(self.name.clone())),
            Ended::Expired(core, waited) => Err(self.timeout(Op::Sample, &core, waited, out.len(), batch_size)),
        }
    }

    /// Inserts rows `from..` of `batch` while the rate limiter allows, waiting at most `timeout` for
    /// room; returns the first row not inserted (`batch.len()` when done). Unlike [`Table::insert`],
    /// running out of time is not an error: the caller keeps the rest. The batch is checked whole when
    /// `from` is 0.
    pub fn insert_some(&self, batch: &Transitions, from: usize, timeout: Duration) -> Result<usize> {
        let waiting = Waiting::new(Op::Insert, Expiry::Return);
        let mut core = self.lock();
        if from == 0 {
            core.check(batch)?;
        }
        let mut done = from.min(batch.len());
        let ended = self.wait_blocking(core, waiting, Some(timeout), |core| {
            done = self.insert_admitted(core, batch, done);
            (done == batch.len()).then_some(done)
        });
        match ended {
            Ended::Done(n) => Ok(n),
            Ended::Closed => Err(Error::Closed(self.name.clone())),
            Ended::Expired(..) => Ok(done),
        }
    }

    /// Draws a whole batch of `batch_size` items into `out` once the rate limiter admits all of them
    /// at once, waiting at most `timeout`; returns false (nothing drawn) when time runs out. A batch
    /// size whose wait could deadlock the limiter is refused.
    pub fn try_sample_into(&self, batch_size: usize, out: &mut SampledBatch, timeout: Duration) -> Result<bool> {
        let waiting = Waiting::new(Op::Sample, Expiry::Return);
        self.check_sample(batch_size, out)?;
        let core = self.lock();
        match self
            .wait_blocking(core, waiting, Some(timeout), |core| self.sample_whole(core, batch_size, out).then_some(()))
        {
            Ended::Done(()) => Ok(true),
            Ended::Closed => Err(Error::Closed(self.name.clone())),
            Ended::Expired(..) => Ok(false),
        }
    }

    /// A freshly allocated batch of `batch_size` items (see [`Table::sample_into`]).
    pub fn sample(&self, batch_size: usize, timeout: Option<Duration>) -> Result<SampledBatch> {
        let mut out = SampledBatch::default();
        self.sample_into(batch_size, &mut out, timeout)?;
        Ok(out)
    }

    /// [`Table::insert`] for async callers (waiting without blocking the executor), exactly once: inserts
    /// the rows of `batch` that the table does not already hold from its writer (`mark`; every
    /// row without one), waiting on the rate limiter as needed (at most `timeout`). On a timeout the
    /// error's `done` counts the rows of `batch` the table holds (stored now or before): a resend of the
    /// rest starts there. Rows already held are skipped and counted as duplicates.
    pub async fn insert_marked_async(
        &self,
        batch: &Transitions,
        mark: Option<Mark<'_>>,
        timeout: Option<Duration>,
    ) -> std::result::Result<Inserted, InsertError> {
        let fail = |error, held| InsertError { error, held };
        let waiting = Waiting::new(Op::Insert, Expiry::Fail);
        let mut done = 0;
        let mut skipped = 0;
        let mut checked = false;
        let ended = self
            .wait_async(waiting, timeout, |core| {
                if !checked {
                    if let Err(e) = core.check(batch) {
                        return Some(Err(e));
                    }
                    checked = true;
                    if let Some(m) = mark {
                        skipped = core.writers.already_stored(m, batch.len());
                        core.duplicates += skipped as u64;
                        done = skipped;
                    }
                }
                let next = self.insert_admitted(core, batch, done);
                if let Some(m) = mark.filter(|_| next > done) {
                    core.writers.record(m, m.offset + done as u32, m.offset + next as u32);
                }
                done = next;
                (done == batch.len()).then_some(Ok(()))
            })
            .await;
        match ended {
            Ended::Done(Ok(())) => Ok(Inserted { stored: done - skipped, duplicates: skipped }),
            Ended::Done(Err(e)) => Err(fail(e, 0)),
            Ended::Closed => Err(fail(Error::Closed(self.name.clone()), done)),
            Ended::Expired(core, waited) => Err(fail(self.timeout(Op::Insert, &core, waited, done, batch.len()), done)),
        }
    }

    /// Draws a whole batch of `batch_size` items into `out` once the rate limiter admits all of them at
    /// once (an async [`Table::try_sample_into`]): a call that times out or is dropped has drawn nothing,
    /// so no sample is spent without being delivered. A batch size whose wait could deadlock the limiter
    /// is refused.
    pub async fn sample_async(
        &self,
        batch_size: usize,
        out: &mut SampledBatch,
        timeout: Option<Duration>,
    ) -> Result<()> {
        let waiting = Waiting::new(Op::Sample, Expiry::Fail);
        self.check_sample(batch_size, out)?;
        match self.wait_async(waiting, timeout, |core| self.sample_whole(core, batch_size, out).then_some(())).await {
            Ended::Done(()) => Ok(()),
            Ended::Closed => Err(Error::Closed(self.name.clone())),
            Ended::Expired(core, waited) => Err(self.timeout(Op::Sample, &core, waited, 0, batch_size)),
        }
    }

    /// Clears `out` for a batch of `batch_size`, refusing a size of 0 or one the limiter's band cannot
    /// admit at once.
    pub fn check_sample(&self, batch_size: usize, out: &mut SampledBatch) -> Result<()> {
        let core = self.lock();
        out.clear(core.cfg.observation_dim, core.cfg.action_dim);
        if batch_size == 0 {
            return Err(Error::invalid("batch_size", "must be at least 1"));
        }
        if !core.limiter.batch_fits(batch_size) {
            return Err(Error::invalid(
                "batch_size",
                format!(
                    "{batch_size} is wider than the rate limiter of table {:?} admits at once ({}): it would wait forever",
                    self.name,
                    core.limiter.describe(core.size)
                ),
            ));
        }
        Ok(())
    }

    /// Sets the priority of each live item in `keys`; keys of items removed since are skipped. Returns
    /// how many changed. Only prioritized tables take priorities.
    pub fn update_priorities(&self, keys: &[u64], priorities: &[f64]) -> Result<usize> {
        if keys.len() != priorities.len() {
            return Err(Error::invalid("priority", format!("has {} values for {} keys", priorities.len(), keys.len())));
        }
        if let Some(i) = priorities.iter().position(|p| !(p.is_finite() && *p >= 0.0)) {
            return Err(Error::invalid(
                format!("priority[{i}]"),
                format!("{} must be a finite number ≥ 0", priorities[i]),
            ));
        }
        let mut core = self.lock();
        if !matches!(core.cfg.sampler, SamplerConfig::Prioritized { .. }) {
            return Err(Error::invalid("table", format!("{:?} samples uniformly: priorities do not apply", self.name)));
        }
        let mut updated = 0;
        for (&k, &p) in keys.iter().zip(priorities) {
            if let Some(slot) = core.slot_of(k) {
                core.set_priority(slot, p);
                updated += 1;
            }
        }
        Ok(updated)
    }

    /// The probability with which the next draw picks each stored item, by key, oldest first: what the
    /// sampler uses (for tests and tools).
    pub fn item_probabilities(&self) -> Vec<(u64, f64)> {
        self.lock().item_probabilities()
    }

    /// Every stored item, oldest first, with its key and times sampled (for tests and tools).
    pub fn items(&self) -> (Transitions, Vec<u64>, Vec<u32>) {
        let core = self.lock();
        let mut t = Transitions::with_capacity(core.cfg.observation_dim, core.cfg.action_dim, core.size);
        let mut keys = Vec::with_capacity(core.size);
        let mut times = Vec::with_capacity(core.size);
        for s in core.live_slots() {
            t.push(core.item(s)).expect("stored rows have the table's dimensions");
            keys.push(core.key[s]);
            times.push(core.times_sampled[s]);
        }
        (t, keys, times)
    }
}
