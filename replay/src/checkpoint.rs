//! Checkpoints of a table: one file per table, written atomically, verified whole before loading.
//!
//! # Format, version 1 (all integers little-endian)
//! | bytes | content |
//! |---|---|
//! | 8 | magic `GENEPIRB` |
//! | 4 | format version (`u32`, 1) |
//! | 4 | header length H (`u32`) |
//! | H | header: UTF-8 JSON ([`Header`]: table config, item count, counters, limiter, sampler RNG state, the writers' memory) |
//! | 8·n | keys (`u64`), oldest item first |
//! | 4·n·od | observations (`f32`) |
//! | 4·n·ad | actions (`f32`) |
//! | 4·n | rewards (`f32`) |
//! | 4·n | discounts (`f32`) |
//! | 4·n·od | next observations (`f32`) |
//! | 4·n | agent ids (`u32`) |
//! | 8·n | policy versions (`u64`) |
//! | 4·n | times sampled (`u32`) |
//! | 8·n | priorities (`f64`) |
//! | 4 | CRC-32 (IEEE) of every byte before it |
//!
//! Writing goes to `<file>.tmp`, is fsynced, renamed over `<file>`, and the directory fsynced, so a
//! crash leaves either the old or the new checkpoint. Reading checks the magic, version, length and
//! checksum before building anything: a corrupt or truncated file is refused and loads nothing.

use crate::config::TableConfig;
use crate::error::{Error, Result};
use crate::limiter::RateLimiter;
use crate::store::Store;
use crate::table::Table;
use crate::writers::Writers;
use genepi_proto::transitions::TransitionRef;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;

const MAGIC: &[u8; 8] = b"GENEPIRB";
/// The format version this build writes and reads.
pub const FORMAT_VERSION: u32 = 1;

/// The JSON header of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    /// The table's config when it was written.
    pub table: TableConfig,
    /// Items in the file.
    pub items: u64,
    /// Next key to hand out.
    pub next_key: u64,
    /// Limiter counters.
    pub limiter: RateLimiter,
    /// Items ever sampled, removed; batches rejected.
    pub sampled: u64,
    /// Items removed.
    pub removed: u64,
    /// Batches refused.
    pub rejected: u64,
    /// Largest priority seen (the priority of new items).
    pub max_priority: f64,
    /// Sampler RNG: ChaCha8 seed (hex), stream and word position.
    pub rng_seed: String,
    /// RNG stream.
    pub rng_stream: u64,
    /// RNG word position (decimal string: a u128).
    pub rng_word_pos: String,
    /// The exactly-once memory: rows held of each writer's recent batches (absent in checkpoints
    /// written before it travelled with them: an empty memory).
    #[serde(default)]
    pub writers: Writers,
    /// Written by a closed table, when its shard stopped: nothing was taken after it.
    #[serde(default)]
    pub final_checkpoint: bool,
    /// Restores from checkpoints that were not final, before this one was written.
    #[serde(default)]
    pub crash_restores: u32,
}

fn err(path: &Path, problem: impl Into<String>) -> Error {
    Error::Checkpoint { path: path.display().to_string(), problem: problem.into() }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn unhex(s: &str) -> Option<[u8; 32]> {
    if s.len() != 64 {
        return None;
    }
    let mut out = [0u8; 32];
    for (i, o) in out.iter_mut().enumerate() {
        *o = u8::from_str_radix(&s[2 * i..2 * i + 2], 16).ok()?;
    }
    Some(out)
}

/// Encodes the table's state (under its lock) into checkpoint bytes.
pub fn encode(table: &Table) -> Vec<u8> {
    let core = table.lock();
    let slots: Vec<usize> = core.live_slots().collect();
    let header = Header {
        table: core.cfg.clone(),
        items: slots.len() as u64,
        next_key: core.next_key,
        limiter: core.limiter.clone(),
        sampled: core.sampled,
        removed: core.removed,
        rejected: core.rejected,
        max_priority: core.max_priority,
        rng_seed: hex(&core.rng.get_seed()),
        rng_stream: core.rng.get_stream(),
        rng_word_pos: core.rng.get_word_pos().to_string(),
        writers: core.writers.clone(),
        final_checkpoint: core.closed,
        crash_restores: core.crash_restores,
    };
    let json = serde_json::to_vec(&header).expect("the header serialises");
    let (od, ad) = (core.cfg.observation_dim, core.cfg.action_dim);
    let n = slots.len();
    let mut out = Vec::with_capacity(24 + json.len() + n * (8 * 3 + 4 * (2 * od + ad + 5)));
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(&json);
    let put_f32 = |out: &mut Vec<u8>, xs: &[f32]| xs.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
    for &s in &slots {
        out.extend_from_slice(&core.key[s].to_le_bytes());
    }
    for &s in &slots {
        put_f32(&mut out, &core.obs[s * od..(s + 1) * od]);
    }
    for &s in &slots {
        put_f32(&mut out, &core.act[s * ad..(s + 1) * ad]);
    }
    for &s in &slots {
        out.extend_from_slice(&core.rew[s].to_le_bytes());
    }
    for &s in &slots {
        out.extend_from_slice(&core.disc[s].to_le_bytes());
    }
    for &s in &slots {
        put_f32(&mut out, &core.next_obs[s * od..(s + 1) * od]);
    }
    for &s in &slots {
        out.extend_from_slice(&core.agent[s].to_le_bytes());
    }
    for &s in &slots {
        out.extend_from_slice(&core.version[s].to_le_bytes());
    }
    for &s in &slots {
        out.extend_from_slice(&core.times_sampled[s].to_le_bytes());
    }
    for &s in &slots {
        out.extend_from_slice(&core.priority[s].to_le_bytes());
    }
    drop(core);
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    out
}

/// Writes `table` to `path` atomically; returns the items written.
pub fn write(table: &Table, path: &Path) -> Result<u64> {
    let bytes = encode(table);
    let items = {
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes")) as usize;
        let h: Header = serde_json::from_slice(&bytes[16..16 + hlen]).expect("just written");
        h.items
    };
    let tmp = path.with_extension("tmp");
    let io = |source| Error::Io { path: path.to_path_buf(), source };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    {
        let mut f = std::fs::File::create(&tmp).map_err(io)?;
        f.write_all(&bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    std::fs::rename(&tmp, path).map_err(io)?;
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty())
        && let Ok(d) = std::fs::File::open(dir)
    {
        let _ = d.sync_all();
    }
    Ok(items)
}

/// A little-endian reader over a verified byte slice.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Option<&'a [u8]> {
        let s = self.bytes.get(self.at..self.at.checked_add(n)?)?;
        self.at += n;
        Some(s)
    }

    fn u32s(&mut self, n: usize) -> Option<Vec<u32>> {
        Some(self.take(n.checked_mul(4)?)?.chunks_exact(4).map(|c| u32::from_le_bytes(c.try_into().unwrap())).collect())
    }

    fn u64s(&mut self, n: usize) -> Option<Vec<u64>> {
        Some(self.take(n.checked_mul(8)?)?.chunks_exact(8).map(|c| u64::from_le_bytes(c.try_into().unwrap())).collect())
    }

    fn f32s(&mut self, n: usize) -> Option<Vec<f32>> {
        Some(self.take(n.checked_mul(4)?)?.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect())
    }

    fn f64s(&mut self, n: usize) -> Option<Vec<f64>> {
        Some(self.take(n.checked_mul(8)?)?.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap())).collect())
    }
}

/// Decodes checkpoint bytes into a table that behaves as `cfg` says (name and dimensions must match
/// the checkpoint; its items must fit the capacity). Nothing is built unless every check passes.
pub fn decode(bytes: &[u8], cfg: &TableConfig, path: &Path) -> Result<Table> {
    cfg.validate()?;
    if bytes.len() < 20 {
        return Err(err(path, format!("truncated: {} bytes", bytes.len())));
    }
    if &bytes[..8] != MAGIC {
        return Err(err(path, "not a genepi replay checkpoint (bad magic)"));
    }
    let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
    if version != FORMAT_VERSION {
        return Err(err(path, format!("format version {version}, this build reads {FORMAT_VERSION}")));
    }
    let (body, tail) = bytes.split_at(bytes.len() - 4);
    let stored = u32::from_le_bytes(tail.try_into().unwrap());
    if crc32fast::hash(body) != stored {
        return Err(err(path, "checksum mismatch: the file is corrupt or truncated"));
    }
    let mut r = Reader { bytes: body, at: 12 };
    let hlen = r.u32s(1).ok_or_else(|| err(path, "truncated header length"))?[0] as usize;
    let json = r.take(hlen).ok_or_else(|| err(path, "truncated header"))?;
    let h: Header = serde_json::from_slice(json).map_err(|e| err(path, format!("bad header: {e}")))?;
    if h.table.name != cfg.name {
        return Err(err(path, format!("holds table {:?}, expected {:?}", h.table.name, cfg.name)));
    }
    if (h.table.observation_dim, h.table.action_dim) != (cfg.observation_dim, cfg.action_dim) {
        return Err(err(
            path,
            format!(
                "dimensions {}×{} do not match the table's {}×{}",
                h.table.observation_dim, h.table.action_dim, cfg.observation_dim, cfg.action_dim
            ),
        ));
    }
    let n = usize::try_from(h.items).map_err(|_| err(path, "item count too large"))?;
    if n > cfg.capacity {
        return Err(err(path, format!("{n} items do not fit the capacity {}", cfg.capacity)));
    }
    let (od, ad) = (cfg.observation_dim, cfg.action_dim);
    let short = || err(path, "truncated item columns");
    let keys = r.u64s(n).ok_or_else(short)?;
    let obs = r.f32s(n * od).ok_or_else(short)?;
    let act = r.f32s(n * ad).ok_or_else(short)?;
    let rew = r.f32s(n).ok_or_else(short)?;
    let disc = r.f32s(n).ok_or_else(short)?;
    let next_obs = r.f32s(n * od).ok_or_else(short)?;
    let agent = r.u32s(n).ok_or_else(short)?;
    let version = r.u64s(n).ok_or_else(short)?;
    let times = r.u32s(n).ok_or_else(short)?;
    let prio = r.f64s(n).ok_or_else(short)?;
    if r.at != body.len() {
        return Err(err(path, format!("{} unexpected bytes after the columns", body.len() - r.at)));
    }
    if keys.windows(2).any(|w| w[0] >= w[1]) || keys.last().is_some_and(|&k| k >= h.next_key) {
        return Err(err(path, "keys are not increasing below next_key"));
    }
    if let Some(problem) = h.writers.problem() {
        return Err(err(path, format!("bad writers: {problem}")));
    }
    let seed = unhex(&h.rng_seed).ok_or_else(|| err(path, "bad rng_seed"))?;
    let word_pos: u128 = h.rng_word_pos.parse().map_err(|_| err(path, "bad rng_word_pos"))?;
    let mut rng = <ChaCha8Rng as rand::SeedableRng>::from_seed(seed);
    rng.set_stream(h.rng_stream);
    rng.set_word_pos(word_pos);

    let mut core = Store::new(cfg.clone(), rng);
    for i in 0..n {
        let t = TransitionRef {
            observation: &obs[i * od..(i + 1) * od],
            action: &act[i * ad..(i + 1) * ad],
            reward: rew[i],
            discount: disc[i],
            next_observation: &next_obs[i * od..(i + 1) * od],
            agent_id: agent[i],
            policy_version: version[i],
        };
        core.store(keys[i], t, prio[i], times[i]);
    }
    core.next_key = h.next_key;
    core.max_priority = h.max_priority;
    core.limiter = restore_limiter(h.limiter, cfg);
    core.sampled = h.sampled;
    core.removed = h.removed;
    core.rejected = h.rejected;
    core.writers = h.writers;
    // Restored from a checkpoint the shard did not write as it stopped: it was killed, and whatever it
    // acknowledged after this checkpoint is gone.
    core.crash_restores = h.crash_restores + u32::from(!h.final_checkpoint);
    Ok(Table::from_core(core))
}

/// The saved counters under the running table's limiter config.
fn restore_limiter(saved: RateLimiter, cfg: &TableConfig) -> RateLimiter {
    let mut l = RateLimiter::new(cfg.rate_limiter.clone());
    l.inserts = saved.inserts;
    l.samples = saved.samples;
    l.insert_waits = saved.insert_waits;
    l.sample_waits = saved.sample_waits;
    l
}

/// Reads and decodes `path` (see [`decode`]).
pub fn read(path: &Path, cfg: &TableConfig) -> Result<Table> {
    let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
    decode(&bytes, cfg, path)
}
