//! Exactly-once inserts from a writer's view: for every writer, how many rows of each of its recent
//! batches a table already holds, so that a batch resent after a lost reply, or the rest of a batch
//! after a partial insert, stores each row once. Bounded in writers and in batches per writer. The
//! memory travels in the table's checkpoint, so that a resend reaching a shard restored from a
//! checkpoint that holds its rows is not stored twice.

use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};

/// Writers a table remembers; beyond, the one unheard of longest is forgotten.
pub const MAX_WRITERS: usize = 4096;
/// Batches remembered per writer (its most recent sequence numbers).
pub const MAX_BATCHES_PER_WRITER: usize = 1024;
/// Longest writer id, bytes.
pub const MAX_WRITER_BYTES: usize = 128;

/// Where an inserted message sits in its writer's stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mark<'a> {
    /// The writer's id.
    pub writer: &'a str,
    /// The batch's number in the writer's sequence.
    pub sequence: u64,
    /// Index of the message's first row within that batch.
    pub offset: u32,
}

impl<'a> Mark<'a> {
    /// The mark of a wire message (`None` without a writer), checked.
    pub fn of(writer: &'a str, sequence: u64, offset: u32) -> Result<Option<Self>> {
        if writer.is_empty() {
            if sequence != 0 || offset != 0 {
                return Err(Error::invalid("writer", "is empty but sequence or offset is set"));
            }
            return Ok(None);
        }
        if writer.len() > MAX_WRITER_BYTES {
            return Err(Error::invalid("writer", format!("is {} bytes, at most {MAX_WRITER_BYTES}", writer.len())));
        }
        if writer.chars().any(char::is_control) {
            return Err(Error::invalid("writer", "contains control characters"));
        }
        Ok(Some(Self { writer, sequence, offset }))
    }
}

/// Ranges of rows per batch a writer may have spread over shards (a partial insert here, its rest
/// elsewhere, a resend here): a handful at most; beyond, the oldest range is forgotten.
const MAX_RANGES: usize = 8;

#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
struct Writer {
    /// Rows held of each recent batch, as disjoint ranges `[start, end)`.
    stored: BTreeMap<u64, Vec<(u32, u32)>>,
    last_used: u64,
    /// Every row stored for this writer (for the run's accounting: what its actor says it sent).
    #[serde(default)]
    rows: u64,
}

/// The table's memory of its writers.
#[derive(Debug, Default, Clone, PartialEq, Serialize, Deserialize)]
pub struct Writers {
    writers: HashMap<String, Writer>,
    tick: u64,
}

impl Writers {
    /// Rows of the message at `mark` (of `len` rows) that the table already holds, counted from the
    /// message's first row: the caller stores only the rows from there on. (A message is always the
    /// tail of its batch from `offset`, stored in order, so what a shard holds of it is a prefix.)
    pub fn already_stored(&self, mark: Mark<'_>, len: usize) -> usize {
        let ranges = self.writers.get(mark.writer).and_then(|w| w.stored.get(&mark.sequence));
        let held = ranges
            .and_then(|r| r.iter().find(|&&(a, b)| a <= mark.offset && mark.offset < b))
            .map_or(0, |&(_, b)| (b - mark.offset) as usize);
        held.min(len)
    }

    /// Records that rows `from..upto` of the batch at `mark` are stored.
    pub fn record(&mut self, mark: Mark<'_>, from: u32, upto: u32) {
        if upto <= from {
            return;
        }
        self.tick += 1;
        let tick = self.tick;
        if !self.writers.contains_key(mark.writer) && self.writers.len() >= MAX_WRITERS {
            let oldest = self.writers.iter().min_by_key(|(_, w)| w.last_used).map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                self.writers.remove(&k);
            }
        }
        let w = self.writers.entry(mark.writer.to_owned()).or_default();
        w.last_used = tick;
        w.rows += u64::from(upto - from);
        let ranges = w.stored.entry(mark.sequence).or_default();
        ranges.push((from, upto));
        ranges.sort_unstable();
        let mut merged: Vec<(u32, u32)> = Vec::with_capacity(ranges.len());
        for &(a, b) in ranges.iter() {
            match merged.last_mut() {
                Some(last) if a <= last.1 => last.1 = last.1.max(b),
                _ => merged.push((a, b)),
            }
        }
        while merged.len() > MAX_RANGES {
            merged.remove(0);
        }
        *ranges = merged;
        while w.stored.len() > MAX_BATCHES_PER_WRITER {
            w.stored.pop_first();
        }
    }

    /// Rows stored per remembered writer, by writer id.
    pub fn rows(&self) -> Vec<(String, u64)> {
        let mut v: Vec<_> = self.writers.iter().map(|(k, w)| (k.clone(), w.rows)).collect();
        v.sort_unstable();
        v
    }

    /// Writers remembered.
    pub fn len(&self) -> usize {
        self.writers.len()
    }

    /// True when no writer is remembered.
    pub fn is_empty(&self) -> bool {
        self.writers.is_empty()
    }

    /// What is wrong with a memory read back from a checkpoint (beyond the bounds a table keeps, or
    /// ranges that are empty, overlapping or out of order), if anything.
    pub fn problem(&self) -> Option<String> {
        if self.writers.len() > MAX_WRITERS {
            return Some(format!("{} writers, at most {MAX_WRITERS}", self.writers.len()));
        }
        for (name, w) in &self.writers {
            if name.is_empty() || name.len() > MAX_WRITER_BYTES || w.last_used > self.tick {
                return Some(format!("writer {name:?}: bad name or use tick"));
            }
            if w.stored.len() > MAX_BATCHES_PER_WRITER {
                return Some(format!("writer {name:?}: {} batches, at most {MAX_BATCHES_PER_WRITER}", w.stored.len()));
            }
            for (seq, ranges) in &w.stored {
                let ordered = ranges.iter().all(|&(a, b)| a < b) && ranges.windows(2).all(|r| r[0].1 < r[1].0);
                if ranges.is_empty() || ranges.len() > MAX_RANGES || !ordered {
                    return Some(format!("writer {name:?} batch {seq}: bad row ranges {ranges:?}"));
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_are_counted_once() {
        let mut w = Writers::default();
        let m = |seq, offset| Mark { writer: "actor-1", sequence: seq, offset };
        assert_eq!(w.already_stored(m(7, 0), 10), 0);
        w.record(m(7, 0), 0, 4);
        // The whole batch again: 4 rows held; its rest from row 4: nothing held.
        assert_eq!(w.already_stored(m(7, 0), 10), 4);
        assert_eq!(w.already_stored(m(7, 4), 6), 0);
        assert_eq!(w.already_stored(m(7, 2), 8), 2);
        // Rows 4..7 went to another shard; the rest from 7 comes here.
        w.record(m(7, 7), 7, 10);
        assert_eq!(w.already_stored(m(7, 7), 3), 3);
        assert_eq!(w.already_stored(m(7, 4), 6), 0);
        w.record(m(7, 4), 4, 7);
        assert_eq!(w.already_stored(m(7, 0), 10), 10);
        assert_eq!(w.already_stored(m(8, 0), 10), 0, "another batch");
        assert!(Mark::of("", 3, 0).is_err());
        assert!(Mark::of(&"x".repeat(200), 0, 0).is_err());
        assert_eq!(Mark::of("", 0, 0).unwrap(), None);
    }

    #[test]
    fn memory_is_bounded() {
        let mut w = Writers::default();
        for i in 0..(MAX_WRITERS + 10) {
            let name = format!("w{i}");
            w.record(Mark { writer: &name, sequence: 0, offset: 0 }, 0, 1);
        }
        assert_eq!(w.len(), MAX_WRITERS);
        for s in 0..(MAX_BATCHES_PER_WRITER as u64 + 50) {
            w.record(Mark { writer: "one", sequence: s, offset: 0 }, 0, 1);
        }
        assert_eq!(w.writers["one"].stored.len(), MAX_BATCHES_PER_WRITER);
    }
}
