//! [`Table`]: a fixed-capacity, columnar store of transitions with a sampler, a FIFO remover, an
//! optional `max_times_sampled` remover and a Reverb-style rate limiter. Usable in-process from
//! threads (blocking calls) and from async tasks (`*_async` calls) at once.

use crate::config::{SamplerConfig, TableConfig};
use crate::error::{Error, Result};
use crate::limiter::RateLimiter;
use crate::sum_tree::SumTree;
use crate::writers::{Mark, Writers};
use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;
use std::sync::{Condvar, Mutex, MutexGuard, PoisonError};
use std::time::{Duration, Instant};

/// A sampled batch: the transitions plus what prioritized replay needs.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampledBatch {
    /// The transitions, in draw order (with replacement: an item can appear twice).
    pub transitions: Transitions,
    /// Item keys, for [`Table::update_priorities`].
    pub keys: Vec<u64>,
    /// Probability with which each item was drawn.
    pub probabilities: Vec<f64>,
    /// Importance weights `(N·P)^(−β)`, normalised to a batch maximum of 1 (all 1 when uniform).
    pub weights: Vec<f32>,
}

impl SampledBatch {
    /// An empty batch with room for `capacity` items of these dimensions.
    pub fn with_capacity(observation_dim: usize, action_dim: usize, capacity: usize) -> Self {
        Self {
            transitions: Transitions::with_capacity(observation_dim, action_dim, capacity),
            keys: Vec::with_capacity(capacity),
            probabilities: Vec::with_capacity(capacity),
            weights: Vec::with_capacity(capacity),
        }
    }

    fn clear(&mut self, observation_dim: usize, action_dim: usize) {
        self.transitions.observation_dim = observation_dim;
        self.transitions.action_dim = action_dim;
        self.transitions.clear();
        self.keys.clear();
        self.probabilities.clear();
        self.weights.clear();
    }

    /// Items in the batch.
    pub fn len(&self) -> usize {
        self.keys.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.keys.is_empty()
    }
}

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

/// A snapshot of a table's state.
#[derive(Debug, Clone, PartialEq)]
pub struct TableInfo {
    /// The table's config.
    pub config: TableConfig,
    /// Items held.
    pub size: usize,
    /// Items ever inserted.
    pub inserted: u64,
    /// Items ever sampled.
    pub sampled: u64,
    /// Items removed (by capacity or by `max_times_sampled`).
    pub removed: u64,
    /// Batches refused as bad input.
    pub rejected_batches: u64,
    /// Rows sent again that the table already held (skipped, not stored twice).
    pub duplicates: u64,
    /// The limiter's counters.
    pub limiter: RateLimiter,
    /// Rows stored per writer (the writers the exactly-once memory holds), by writer id.
    pub writers: Vec<(String, u64)>,
    /// Times the table was restored from a checkpoint that was not its final one (a killed shard).
    pub crash_restores: u32,
}

/// The state behind the table's lock.
#[derive(Debug)]
pub(crate) struct Core {
    pub cfg: TableConfig,
    // Columns, indexed by slot.
    pub obs: Vec<f32>,
    pub act: Vec<f32>,
    pub rew: Vec<f32>,
    pub disc: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub agent: Vec<u32>,
    pub version: Vec<u64>,
    pub key: Vec<u64>,
    pub times_sampled: Vec<u32>,
    pub priority: Vec<f64>,
    pub live: Vec<bool>,
    free: Vec<u32>,
    /// (key, slot) in insertion order; entries of removed items are skipped lazily.
    pub fifo: VecDeque<(u64, u32)>,
    /// Live slots, for uniform draws, and each slot's index in it.
    members: Vec<u32>,
    member_pos: Vec<u32>,
    tree: Option<SumTree>,
    pub max_priority: f64,
    pub size: usize,
    pub next_key: u64,
    pub limiter: RateLimiter,
    pub sampled: u64,
    pub removed: u64,
    pub rejected: u64,
    pub rng: ChaCha8Rng,
    /// Rows already stored per writer and batch (exactly-once inserts).
    pub writers: Writers,
    /// Rows sent again that the table already held, skipped.
    pub duplicates: u64,
    /// Restores from a checkpoint other than the final one (see [`TableInfo::crash_restores`]).
    pub crash_restores: u32,
    /// Closed: no call is taken any more (a checkpoint now is the table's final one).
    pub closed: bool,
}

impl Core {
    pub fn new(cfg: TableConfig, rng: ChaCha8Rng) -> Self {
        let (c, od, ad) = (cfg.capacity, cfg.observation_dim, cfg.action_dim);
        let tree = matches!(cfg.sampler, SamplerConfig::Prioritized { .. }).then(|| SumTree::new(c));
        Core {
            limiter: RateLimiter::new(cfg.rate_limiter.clone()),
            obs: vec![0.0; c * od],
            act: vec![0.0; c * ad],
            rew: vec![0.0; c],
            disc: vec![0.0; c],
            next_obs: vec![0.0; c * od],
            agent: vec![0; c],
            version: vec![0; c],
            key: vec![0; c],
            times_sampled: vec![0; c],
            priority: vec![0.0; c],
            live: vec![false; c],
            free: (0..c as u32).rev().collect(),
            fifo: VecDeque::with_capacity(c),
            members: Vec::with_capacity(c),
            member_pos: vec![0; c],
            tree,
            max_priority: 1.0,
            size: 0,
            next_key: 0,
            sampled: 0,
            removed: 0,
            rejected: 0,
            rng,
            writers: Writers::default(),
            duplicates: 0,
            crash_restores: 0,
            closed: false,
            cfg,
        }
    }

    /// Refuses a batch that does not fit this table; counts the refusal.
    fn check(&mut self, batch: &Transitions) -> Result<()> {
        let r = self.check_inner(batch);
        if r.is_err() {
            self.rejected += 1;
        }
        r
    }

    fn check_inner(&self, batch: &Transitions) -> Result<()> {
        if batch.observation_dim != self.cfg.observation_dim {
            return Err(Error::invalid(
                "observation_dim",
                format!("is {}, table {:?} holds {}", batch.observation_dim, self.cfg.name, self.cfg.observation_dim),
            ));
        }
        if batch.action_dim != self.cfg.action_dim {
            return Err(Error::invalid(
                "action_dim",
                format!("is {}, table {:?} holds {}", batch.action_dim, self.cfg.name, self.cfg.action_dim),
            ));
        }
        batch.validate()?;
        if batch.is_empty() {
            return Err(Error::invalid("size", "the batch is empty"));
        }
        Ok(())
    }

    /// Inserts rows `from..` while the limiter allows; returns the first row not inserted.
    fn insert_some(&mut self, batch: &Transitions, from: usize) -> usize {
        let mut i = from;
        while i < batch.len() && self.limiter.can_insert(self.size) {
            let t = batch.get(i).expect("row in range");
            let p = self.max_priority;
            self.insert_one(t, p, 0);
            i += 1;
        }
        i
    }

    /// Stores one item with a fresh key (evicting the oldest item when full).
    pub fn insert_one(&mut self, t: TransitionRef<'_>, priority: f64, times_sampled: u32) -> u64 {
        let key = self.next_key;
        self.next_key += 1;
        self.store(key, t, priority, times_sampled);
        self.limiter.inserts += 1;
        key
    }

    /// Stores one item under `key` (restore uses this with the saved keys).
    pub fn store(&mut self, key: u64, t: TransitionRef<'_>, priority: f64, times_sampled: u32) {
        if self.size == self.cfg.capacity {
            self.evict_oldest();
        }
        let slot = self.free.pop().expect("a free slot after eviction") as usize;
        let (od, ad) = (self.cfg.observation_dim, self.cfg.action_dim);
        self.obs[slot * od..(slot + 1) * od].copy_from_slice(t.observation);
        self.act[slot * ad..(slot + 1) * ad].copy_from_slice(t.action);
        self.next_obs[slot * od..(slot + 1) * od].copy_from_slice(t.next_observation);
        self.rew[slot] = t.reward;
        self.disc[slot] = t.discount;
        self.agent[slot] = t.agent_id;
        self.version[slot] = t.policy_version;
        self.key[slot] = key;
        self.times_sampled[slot] = times_sampled;
        self.live[slot] = true;
        self.set_priority(slot, priority);
        self.member_pos[slot] = self.members.len() as u32;
        self.members.push(slot as u32);
        self.fifo.push_back((key, slot as u32));
        self.size += 1;
        // Entries of items removed by max_times_sampled pile up only until here.
        if self.fifo.len() > 2 * self.cfg.capacity.max(16) {
            let (key, live) = (&self.key, &self.live);
            self.fifo.retain(|&(k, s)| live[s as usize] && key[s as usize] == k);
        }
    }

    fn set_priority(&mut self, slot: usize, priority: f64) {
        self.priority[slot] = priority;
        self.max_priority = self.max_priority.max(priority);
        if let (Some(tree), SamplerConfig::Prioritized { alpha, .. }) = (&mut self.tree, &self.cfg.sampler) {
            tree.set(slot, priority.powf(*alpha));
        }
    }

    fn evict_oldest(&mut self) {
        while let Some((k, s)) = self.fifo.pop_front() {
            if self.live[s as usize] && self.key[s as usize] == k {
                self.remove_slot(s as usize);
                return;
            }
        }
    }

    fn remove_slot(&mut self, slot: usize) {
        self.live[slot] = false;
        let pos = self.member_pos[slot] as usize;
        let last = *self.members.last().expect("a live slot is a member");
        self.members.swap_remove(pos);
        if last as usize != slot {
            self.member_pos[last as usize] = pos as u32;
        }
        if let Some(tree) = &mut self.tree {
            tree.set(slot, 0.0);
        }
        self.free.push(slot as u32);
        self.size -= 1;
        self.removed += 1;
    }

    /// Draws items into `out` until it holds `want` or the limiter says stop; raw importance weights
    /// `(N·P)^(−β)` are left in `out.weights`.
    fn sample_some(&mut self, out: &mut SampledBatch, want: usize) {
        let (od, ad) = (self.cfg.observation_dim, self.cfg.action_dim);
        while out.len() < want && self.size > 0 && self.limiter.can_sample(self.size) {
            let n = self.size as f64;
            let (slot, p, w) = match (&self.tree, &self.cfg.sampler) {
                // Every priority 0 (or the sums overflowed): no item is likelier than another, so draw
                // uniformly rather than divide by a zero total.
                (Some(tree), SamplerConfig::Prioritized { beta, .. })
                    if tree.total() > 0.0 && tree.total().is_finite() =>
                {
                    let total = tree.total();
                    let slot = tree.find(self.rng.random::<f64>() * total);
                    let p = tree.get(slot) / total;
                    (slot, p, (n * p).powf(-beta))
                }
                _ => (self.members[self.rng.random_range(0..self.members.len())] as usize, 1.0 / n, 1.0),
            };
            let t = &mut out.transitions;
            t.observation.extend_from_slice(&self.obs[slot * od..(slot + 1) * od]);
            t.action.extend_from_slice(&self.act[slot * ad..(slot + 1) * ad]);
            t.next_observation.extend_from_slice(&self.next_obs[slot * od..(slot + 1) * od]);
            t.reward.push(self.rew[slot]);
            t.discount.push(self.disc[slot]);
            t.agent_id.push(self.agent[slot]);
            t.policy_version.push(self.version[slot]);
            out.keys.push(self.key[slot]);
            out.probabilities.push(p);
            out.weights.push(w as f32);
            self.times_sampled[slot] += 1;
            self.limiter.samples += 1;
            self.sampled += 1;
            if self.cfg.max_times_sampled.is_some_and(|m| self.times_sampled[slot] >= m) {
                self.remove_slot(slot);
            }
        }
    }

    /// The live slot holding `key`, if any.
    fn slot_of(&self, key: u64) -> Option<usize> {
        let i = self.fifo.binary_search_by_key(&key, |&(k, _)| k).ok()?;
        let s = self.fifo[i].1 as usize;
        (self.live[s] && self.key[s] == key).then_some(s)
    }

    /// Live slots, oldest first.
    pub fn live_slots(&self) -> impl Iterator<Item = usize> + '_ {
        self.fifo.iter().filter(|&&(k, s)| self.live[s as usize] && self.key[s as usize] == k).map(|&(_, s)| s as usize)
    }

    /// One stored item, borrowed.
    pub fn item(&self, slot: usize) -> TransitionRef<'_> {
        let (od, ad) = (self.cfg.observation_dim, self.cfg.action_dim);
        TransitionRef {
            observation: &self.obs[slot * od..(slot + 1) * od],
            action: &self.act[slot * ad..(slot + 1) * ad],
            reward: self.rew[slot],
            discount: self.disc[slot],
            next_observation: &self.next_obs[slot * od..(slot + 1) * od],
            agent_id: self.agent[slot],
            policy_version: self.version[slot],
        }
    }
}

/// A replay table shared between threads and tasks.
#[derive(Debug)]
pub struct Table {
    name: String,
    core: Mutex<Core>,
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
    Expired(MutexGuard<'a, Core>, Duration),
}

impl Waiting {
    fn new(op: Op, expiry: Expiry) -> Self {
        Self { op, expiry, start: Instant::now(), waited: false }
    }

    fn turn(&mut self, core: &mut Core, expired: bool) -> Turn {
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
        Ok(Self::from_core(Core::new(cfg, ChaCha8Rng::seed_from_u64(seed))))
    }

    pub(crate) fn from_core(core: Core) -> Self {
        Table {
            name: core.cfg.name.clone(),
            core: Mutex::new(core),
            changed: Condvar::new(),
            changed_async: tokio::sync::Notify::new(),
        }
    }

    pub(crate) fn lock(&self) -> MutexGuard<'_, Core> {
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
        let c = self.lock();
        TableInfo {
            config: c.cfg.clone(),
            size: c.size,
            inserted: c.limiter.inserts,
            sampled: c.sampled,
            removed: c.removed,
            rejected_batches: c.rejected,
            duplicates: c.duplicates,
            limiter: c.limiter.clone(),
            writers: c.writers.rows(),
            crash_restores: c.crash_restores,
        }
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

    fn timeout(&self, op: Op, core: &Core, waited: Duration, done: usize, wanted: usize) -> Error {
        let (op, table, state) = (op.name(), self.name.clone(), core.limiter.describe(core.size));
        Error::Timeout { op, table, waited, state, done, wanted }
    }

    /// Inserts rows `done..` of `batch` that the limiter admits now, waking waiters if any went in;
    /// returns the first row not inserted.
    fn insert_admitted(&self, core: &mut Core, batch: &Transitions, done: usize) -> usize {
        let next = core.insert_some(batch, done);
        if next > done {
            self.wake();
        }
        next
    }

    /// Draws a whole batch of `batch_size` into `out` if the limiter admits all of it now.
    fn sample_whole(&self, core: &mut Core, batch_size: usize, out: &mut SampledBatch) -> bool {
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
        mut core: MutexGuard<'a, Core>,
        mut waiting: Waiting,
        timeout: Option<Duration>,
        mut attempt: impl FnMut(&mut Core) -> Option<T>,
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
        mut attempt: impl FnMut(&mut Core) -> Option<T>,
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

    /// [`Table::insert`] for async callers: waits without blocking the executor.
    pub async fn insert_async(&self, batch: &Transitions, timeout: Option<Duration>) -> Result<usize> {
        self.insert_marked_async(batch, None, timeout).await.map(|i| i.stored).map_err(|e| e.error)
    }

    /// Inserts the rows of `batch` that the table does not already hold from its writer (`mark`; every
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
        let core = self.lock();
        let n = core.size as f64;
        let prioritized = match (&core.tree, &core.cfg.sampler) {
            (Some(tree), SamplerConfig::Prioritized { .. }) if tree.total() > 0.0 && tree.total().is_finite() => {
                Some(tree)
            }
            _ => None,
        };
        core.live_slots()
            .map(|s| {
                let p = prioritized.map_or(1.0 / n, |tree| tree.get(s) / tree.total());
                (core.key[s], p)
            })
            .collect()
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
