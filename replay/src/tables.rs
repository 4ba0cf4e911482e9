//! [`TableSet`]: the named tables of one shard, their checkpoint directory, restore and checkpoint. The
//! service reads it and the server role builds it (`TableSet::open` from a shard's config lives with
//! that config, in [`crate::server`]); it depends on neither.

use crate::checkpoint;
use crate::config::TableConfig;
use crate::error::{Error, Result};
use crate::table::Table;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError};

/// The tables of one shard, by name.
#[derive(Debug)]
pub struct TableSet {
    tables: BTreeMap<String, Arc<Table>>,
    dir: Option<PathBuf>,
    /// Held while checkpoints are written: a periodic checkpoint still running (its blocking task
    /// outlives the aborted timer) and the final one, or a `Checkpoint` call, must not share a
    /// `.tmp` file.
    writing: Mutex<()>,
}

/// Makes `dir` if needed and checks that checkpoints can be written there, so that a bad directory
/// fails at start rather than at shutdown, with the data.
pub fn check_checkpoint_dir(dir: &Path) -> Result<()> {
    let bad = |problem: String| Error::config("checkpoint_dir", format!("{}: {problem}", dir.display()));
    if dir.exists() && !dir.is_dir() {
        return Err(bad("exists and is not a directory".into()));
    }
    std::fs::create_dir_all(dir).map_err(|e| bad(format!("cannot be created: {e}")))?;
    let probe = dir.join(format!(".genepi-write-check-{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| bad(format!("is not writable: {e}")))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}

fn checkpoint_path(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}.replay"))
}

impl TableSet {
    /// Builds the tables of `configs` (checked, with unique names: `ReplayServerConfig::table_configs`),
    /// restoring each from its checkpoint in `dir` when one exists (a corrupt checkpoint is an error:
    /// the shard refuses to start rather than lose or half-load data); table k's sampler is seeded with
    /// `seed + k`.
    pub(crate) fn restore(configs: Vec<TableConfig>, dir: Option<PathBuf>, seed: u64) -> Result<Self> {
        if let Some(dir) = &dir {
            check_checkpoint_dir(dir)?;
        }
        let mut tables = BTreeMap::new();
        for (k, t) in configs.into_iter().enumerate() {
            let restored = match &dir {
                Some(dir) if checkpoint_path(dir, &t.name).exists() => {
                    let table = checkpoint::read(&checkpoint_path(dir, &t.name), &t)?;
                    tracing::info!(table = %t.name, items = table.size(), "restored from checkpoint");
                    Some(table)
                }
                _ => None,
            };
            let table = match restored {
                Some(t) => t,
                None => Table::new(t.clone(), seed.wrapping_add(k as u64))?,
            };
            tables.insert(t.name.clone(), Arc::new(table));
        }
        Ok(Self { tables, dir, writing: Mutex::new(()) })
    }

    /// Tables built in memory (no checkpoints).
    pub fn from_tables(tables: Vec<Arc<Table>>) -> Self {
        Self {
            tables: tables.into_iter().map(|t| (t.name().to_owned(), t)).collect(),
            dir: None,
            writing: Mutex::new(()),
        }
    }

    /// The table `name`.
    pub fn get(&self, name: &str) -> Result<&Arc<Table>> {
        self.tables.get(name).ok_or_else(|| Error::UnknownTable(name.to_owned()))
    }

    /// Every table, by name.
    pub fn iter(&self) -> impl Iterator<Item = &Arc<Table>> {
        self.tables.values()
    }

    /// Writes every table's checkpoint; returns the files and the items written. Calls at the same time
    /// write one after the other.
    pub fn checkpoint(&self) -> Result<(Vec<PathBuf>, u64)> {
        let dir = self.dir.as_ref().ok_or_else(|| Error::Checkpoint {
            path: String::new(),
            problem: "no checkpoint_dir is configured".into(),
        })?;
        let _one_at_a_time = self.writing.lock().unwrap_or_else(PoisonError::into_inner);
        let mut paths = Vec::new();
        let mut items = 0;
        for (name, t) in &self.tables {
            let p = checkpoint_path(dir, name);
            items += checkpoint::write(t, &p)?;
            paths.push(p);
        }
        Ok((paths, items))
    }

    /// Whether checkpoints are configured.
    pub fn checkpoints(&self) -> bool {
        self.dir.is_some()
    }

    /// Closes every table: waiting calls end.
    pub fn close(&self) {
        for t in self.tables.values() {
            t.close();
        }
    }
}
