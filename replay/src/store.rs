//! [`Store`]: the columns of a table's transitions with their sampler (uniform or a sum tree), the FIFO
//! and `max_times_sampled` removers, the exactly-once memory and the rate limiter's counters: the state
//! behind a [`crate::Table`]'s lock, with no lock and no waiting of its own.

use crate::config::{SamplerConfig, TableConfig};
use crate::error::{Error, Result};
use crate::limiter::RateLimiter;
use crate::sum_tree::SumTree;
use crate::writers::Writers;
use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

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

    pub(crate) fn clear(&mut self, observation_dim: usize, action_dim: usize) {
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
pub(crate) struct Store {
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

impl Store {
    pub fn new(cfg: TableConfig, rng: ChaCha8Rng) -> Self {
        let (c, od, ad) = (cfg.capacity, cfg.observation_dim, cfg.action_dim);
        let tree = matches!(cfg.sampler, SamplerConfig::Prioritized { .. }).then(|| SumTree::new(c));
        Store {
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
    pub(crate) fn check(&mut self, batch: &Transitions) -> Result<()> {
        let r = self.check_inner(batch);
        if r.is_err() {
            self.rejected += 1;
        }
        r
    }

    pub(crate) fn check_inner(&self, batch: &Transitions) -> Result<()> {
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
    pub(crate) fn insert_some(&mut self, batch: &Transitions, from: usize) -> usize {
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

    pub(crate) fn set_priority(&mut self, slot: usize, priority: f64) {
        self.priority[slot] = priority;
        self.max_priority = self.max_priority.max(priority);
        if let (Some(tree), SamplerConfig::Prioritized { alpha, .. }) = (&mut self.tree, &self.cfg.sampler) {
            tree.set(slot, priority.powf(*alpha));
        }
    }

    pub(crate) fn evict_oldest(&mut self) {
        while let Some((k, s)) = self.fifo.pop_front() {
            if self.live[s as usize] && self.key[s as usize] == k {
                self.remove_slot(s as usize);
                return;
            }
        }
    }

    pub(crate) fn remove_slot(&mut self, slot: usize) {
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
    pub(crate) fn sample_some(&mut self, out: &mut SampledBatch, want: usize) {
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
    pub(crate) fn slot_of(&self, key: u64) -> Option<usize> {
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

    /// The probability with which the next draw picks each stored item, by key, oldest first.
    pub(crate) fn item_probabilities(&self) -> Vec<(u64, f64)> {
        let n = self.size as f64;
        let prioritized = match (&self.tree, &self.cfg.sampler) {
            (Some(tree), SamplerConfig::Prioritized { .. }) if tree.total() > 0.0 && tree.total().is_finite() => {
                Some(tree)
            }
            _ => None,
        };
        self.live_slots()
            .map(|s| {
                let p = prioritized.map_or(1.0 / n, |tree| tree.get(s) / tree.total());
                (self.key[s], p)
            })
            .collect()
    }

    /// A snapshot of its state.
    pub(crate) fn info(&self) -> TableInfo {
        TableInfo {
            config: self.cfg.clone(),
            size: self.size,
            inserted: self.limiter.inserts,
            sampled: self.sampled,
            removed: self.removed,
            rejected_batches: self.rejected,
            duplicates: self.duplicates,
            limiter: self.limiter.clone(),
            writers: self.writers.rows(),
            crash_restores: self.crash_restores,
        }
    }
}
