//! The run's accounting of transitions: every transition an actor generated is stored once in a shard,
//! dropped with a reason, cut in a call when its actor stopped, still queued at its actor's last report,
//! or lost with a shard killed since its last checkpoint; anything else is unexplained.
//!
//! Actors send their writer's account ([`pb::WriterAccount`]) with every decision-count report; the
//! learner keeps the newest per writer ([`Accounts`]) and, every second, reconciles them with what each
//! shard says it holds per writer ([`pb::TableInfo::writers`]) into the run folder's `accounting.json`
//! ([`Ledger`]), which `genepi audit RUN` reads. A resumed learner continues the accounts it wrote.

use genepi_proto::pb;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Mutex, PoisonError};

/// Problems listed in a reconciliation (the count of unexplained transitions covers all of them).
const MAX_PROBLEMS: usize = 20;

/// One writer's account as the learner keeps it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Account {
    /// The writer id (`actor-3#18c…`): one actor life.
    pub writer: String,
    /// Transitions it generated.
    pub generated: u64,
    /// Acknowledged as stored, per shard address.
    pub stored: BTreeMap<String, u64>,
    /// Dropped beyond the outbox's bound while no shard took batches.
    pub dropped_outbox: u64,
    /// Refused by a shard as bad input.
    pub dropped_refused: u64,
    /// Still queued when the actor stopped.
    pub dropped_shutdown: u64,
    /// In a call cut when the actor stopped (its shard may hold them).
    pub cut_at_shutdown: u64,
    /// The actor stopped and this is its last account.
    #[serde(rename = "final")]
    pub complete: bool,
}

impl Account {
    /// The account of a wire report.
    pub fn from_proto(a: &pb::WriterAccount) -> Self {
        let mut stored = BTreeMap::new();
        for s in &a.stored {
            *stored.entry(s.shard.clone()).or_insert(0) += s.rows;
        }
        Self {
            writer: a.writer.clone(),
            generated: a.generated,
            stored,
            dropped_outbox: a.dropped_outbox,
            dropped_refused: a.dropped_refused,
            dropped_shutdown: a.dropped_shutdown,
            cut_at_shutdown: a.cut_at_shutdown,
            complete: a.r#final,
        }
    }

    /// Acknowledged over every shard.
    pub fn acknowledged(&self) -> u64 {
        self.stored.values().sum()
    }

    /// Dropped for any reason.
    pub fn dropped(&self) -> u64 {
        self.dropped_outbox + self.dropped_refused + self.dropped_shutdown
    }

    /// What the account says is neither stored, dropped nor cut: queued (nothing in a final account).
    fn queued(&self) -> i128 {
        i128::from(self.generated) - i128::from(self.acknowledged() + self.dropped() + self.cut_at_shutdown)
    }
}

/// Checks a report's account: a writer id, bounded shard list, outcomes within what was generated.
pub fn validate(a: &pb::WriterAccount) -> Result<(), String> {
    if a.writer.is_empty() || a.writer.len() > 128 || a.writer.chars().any(char::is_control) {
        return Err("account.writer: must be 1 to 128 bytes without control characters".into());
    }
    if a.stored.len() > 256 {
        return Err(format!("account.stored: {} shards, at most 256", a.stored.len()));
    }
    let outcomes = a
        .stored
        .iter()
        .map(|s| s.rows)
        .chain([a.dropped_outbox, a.dropped_refused, a.dropped_shutdown, a.cut_at_shutdown])
        .try_fold(0u64, u64::checked_add);
    match outcomes {
        Some(n) if n <= a.generated => Ok(()),
        _ => Err(format!("account: stored and dropped add up to more than the {} generated", a.generated)),
    }
}

/// The newest account of every writer heard from.
#[derive(Debug, Default)]
pub struct Accounts {
    writers: Mutex<BTreeMap<String, Account>>,
}

impl Accounts {
    /// Keeps `a` unless the account kept for its writer is final or has seen more.
    pub fn record(&self, a: Account) {
        let mut w = self.writers.lock().unwrap_or_else(PoisonError::into_inner);
        match w.get(&a.writer) {
            Some(old) if old.complete || (old.generated > a.generated && !a.complete) => {}
            _ => {
                w.insert(a.writer.clone(), a);
            }
        }
    }

    /// Every account, by writer.
    pub fn snapshot(&self) -> Vec<Account> {
        self.writers.lock().unwrap_or_else(PoisonError::into_inner).values().cloned().collect()
    }

    /// Takes in the accounts of an earlier life of this run (a resumed learner).
    pub fn restore(&self, accounts: Vec<Account>) {
        for a in accounts {
            self.record(a);
        }
    }
}

/// What one shard holds per writer, summed over its tables.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Holding {
    /// Its address, as the learner and actors reach it.
    pub shard: String,
    /// Whether it answered (an unreachable shard's rows are unverified, not missing).
    pub reachable: bool,
    /// Restores from a checkpoint that was not its final one: it was killed, losing what it took after.
    pub crash_restores: u32,
    /// Rows held per writer.
    pub writers: BTreeMap<String, u64>,
}

impl Holding {
    /// A shard's holding from its `Replay.Info` (or its failure).
    pub fn of<E>(shard: &str, info: &Result<pb::InfoResponse, E>) -> Self {
        let Ok(info) = info else {
            return Self { shard: shard.to_owned(), ..Default::default() };
        };
        let mut writers = BTreeMap::new();
        for t in &info.tables {
            for w in &t.writers {
                *writers.entry(w.writer.clone()).or_insert(0) += w.rows;
            }
        }
        let crash_restores = info.tables.iter().map(|t| t.crash_restores).max().unwrap_or(0);
        Self { shard: shard.to_owned(), reachable: true, crash_restores, writers }
    }
}

/// The reconciliation of the accounts with the shards' holdings: every figure in transitions.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Reconciliation {
    /// Writers (actor lives) heard from, and of those the ones that stopped.
    pub writers: usize,
    /// Writers whose account is final.
    pub final_writers: usize,
    /// Generated by every writer.
    pub generated: u64,
    /// Acknowledged as stored by the shards (as the actors count them).
    pub acknowledged: u64,
    /// Held by the shards for writers with an account (reachable shards).
    pub held: u64,
    /// Dropped beyond the outbox's bound (replay unreachable).
    pub dropped_outbox: u64,
    /// Refused by a shard as bad input.
    pub dropped_refused: u64,
    /// Queued when their actor stopped.
    pub dropped_shutdown: u64,
    /// In calls cut when their actor stopped, and of those the ones a shard holds.
    pub cut_at_shutdown: u64,
    /// Of `cut_at_shutdown`, the ones a shard holds.
    pub cut_held: u64,
    /// Queued at the last report of writers still running or killed (their fate is not known yet).
    pub queued_at_last_report: u64,
    /// Held beyond what writers without a final account had acknowledged at their last report.
    pub held_after_last_report: u64,
    /// Acknowledged by a shard that was killed since, and missing from it: lost with its checkpoint.
    pub lost_with_killed_shards: u64,
    /// Acknowledged by shards that do not answer now.
    pub unverified: u64,
    /// Held for writers the learner never heard from (an actor killed before its first report).
    pub held_without_account: u64,
    /// Transitions no rule explains (0 is the claim).
    pub unexplained: u64,
    /// What was unexplained, writer by writer (the first [`MAX_PROBLEMS`]).
    pub problems: Vec<String>,
}

impl Reconciliation {
    fn problem(&mut self, n: u64, text: String) {
        self.unexplained += n;
        if self.problems.len() < MAX_PROBLEMS {
            self.problems.push(text);
        }
    }
}

/// Reconciles `accounts` with `shards`. Per writer and shard, a shard that holds fewer rows than it
/// acknowledged lost them with a crash if it was restored from a non-final checkpoint, else they are
/// unexplained; rows held beyond the acknowledged are the writer's cut calls (final account, at most
/// `cut_at_shutdown`) or sent after its last report (account not final), else unexplained. A final
/// account must balance on its own: generated = stored + dropped + cut.
pub fn reconcile(accounts: &[Account], shards: &[Holding]) -> Reconciliation {
    let mut r = Reconciliation { writers: accounts.len(), ..Default::default() };
    let by_shard: BTreeMap<&str, &Holding> = shards.iter().map(|h| (h.shard.as_str(), h)).collect();
    for a in accounts {
        r.generated += a.generated;
        r.acknowledged += a.acknowledged();
        r.dropped_outbox += a.dropped_outbox;
        r.dropped_refused += a.dropped_refused;
        r.dropped_shutdown += a.dropped_shutdown;
        r.cut_at_shutdown += a.cut_at_shutdown;
        let queued = a.queued();
        if a.complete {
            r.final_writers += 1;
            if queued != 0 {
                r.problem(
                    queued.unsigned_abs() as u64,
                    format!("{}: its final account is off by {queued} (generated − stored − dropped − cut)", a.writer),
                );
            }
        } else {
            r.queued_at_last_report += queued.max(0) as u64;
        }
        let mut excess = 0u64;
        let mut verified = true;
        let mut shard_names: Vec<&str> = a.stored.keys().map(String::as_str).collect();
        shard_names.extend(shards.iter().filter(|h| h.writers.contains_key(&a.writer)).map(|h| h.shard.as_str()));
        shard_names.sort_unstable();
        shard_names.dedup();
        for s in shard_names {
            let acked = a.stored.get(s).copied().unwrap_or(0);
            let Some(h) = by_shard.get(s) else {
                r.problem(
                    acked,
                    format!("{}: {acked} acknowledged by {s}, a shard the learner does not read", a.writer),
                );
                continue;
            };
            if !h.reachable {
                r.unverified += acked;
                verified = false;
                continue;
            }
            let held = h.writers.get(&a.writer).copied().unwrap_or(0);
            r.held += held;
            if held < acked {
                let missing = acked - held;
                if h.crash_restores > 0 {
                    r.lost_with_killed_shards += missing;
                } else {
                    r.problem(missing, format!("{}: {s} acknowledged {acked} but holds {held}", a.writer));
                }
            } else {
                excess += held - acked;
            }
        }
        if a.complete {
            let cut_held = excess.min(a.cut_at_shutdown);
            r.cut_held += cut_held;
            if excess > cut_held && verified {
                r.problem(
                    excess - cut_held,
                    format!("{}: the shards hold {excess} more than it acknowledged, {cut_held} of them cut", a.writer),
                );
            }
        } else {
            r.held_after_last_report += excess;
        }
    }
    let known: std::collections::BTreeSet<&str> = accounts.iter().map(|a| a.writer.as_str()).collect();
    for h in shards {
        r.held_without_account +=
            h.writers.iter().filter(|(w, _)| !known.contains(w.as_str())).map(|(_, n)| n).sum::<u64>();
    }
    r
}

/// The run folder's `accounting.json`: the reconciliation, and what it was made from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Ledger {
    /// The learner's clock when it was written, seconds.
    pub wall_time_s: f64,
    /// The reconciliation.
    pub reconciliation: Reconciliation,
    /// Every writer's newest account.
    pub writers: Vec<Account>,
    /// Every shard's holding.
    pub shards: Vec<Holding>,
}

impl Ledger {
    /// The ledger of `accounts` against `shards` at `wall_time_s`.
    pub fn new(wall_time_s: f64, writers: Vec<Account>, shards: Vec<Holding>) -> Self {
        Self { wall_time_s, reconciliation: reconcile(&writers, &shards), writers, shards }
    }

    /// Reads `accounting.json`.
    pub fn read(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        serde_json::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Writes it atomically (a temporary file renamed over it).
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        let tmp = path.with_extension("json.tmp");
        std::fs::write(&tmp, serde_json::to_vec_pretty(self).expect("the ledger serialises"))?;
        std::fs::rename(&tmp, path)
    }
}

impl std::fmt::Display for Reconciliation {
    /// A Markdown table of the figures, then the problems.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let rows: [(&str, u64); 15] = [
            ("writers (actor lives)", self.writers as u64),
            ("of them stopped (final account)", self.final_writers as u64),
            ("generated", self.generated),
            ("acknowledged as stored", self.acknowledged),
            ("held by the shards", self.held),
            ("dropped: outbox bound, replay unreachable", self.dropped_outbox),
            ("dropped: refused by a shard", self.dropped_refused),
            ("dropped: queued when the actor stopped", self.dropped_shutdown),
            ("cut in a call when the actor stopped", self.cut_at_shutdown),
            ("queued at the last report (actor running or killed)", self.queued_at_last_report),
            ("held, sent after the last report", self.held_after_last_report),
            ("lost with a killed shard since its checkpoint", self.lost_with_killed_shards),
            ("unverified (shard not answering)", self.unverified),
            ("held for writers never heard from", self.held_without_account),
            ("**unexplained**", self.unexplained),
        ];
        writeln!(f, "| transitions | count |\n|---|---:|")?;
        for (what, n) in rows {
            writeln!(f, "| {what} | {n} |")?;
        }
        for p in &self.problems {
            writeln!(f, "- {p}")?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn account(writer: &str, generated: u64, stored: &[(&str, u64)], complete: bool) -> Account {
        Account {
            writer: writer.into(),
            generated,
            stored: stored.iter().map(|(s, n)| (s.to_string(), *n)).collect(),
            complete,
            ..Default::default()
        }
    }

    fn holding(shard: &str, writers: &[(&str, u64)], crash_restores: u32) -> Holding {
        Holding {
            shard: shard.into(),
            reachable: true,
            crash_restores,
            writers: writers.iter().map(|(w, n)| (w.to_string(), *n)).collect(),
        }
    }

    #[test]
    fn a_clean_run_balances_and_every_kind_of_loss_is_named() {
        // a: stopped cleanly, 100 = 60 + 30 stored + 6 dropped at the bound + 4 cut (2 of them held).
        let mut a = account("a", 100, &[("s0", 60), ("s1", 30)], true);
        (a.dropped_outbox, a.cut_at_shutdown) = (6, 4);
        // b: still running: 50 generated, 40 acknowledged at its last report, 45 held since.
        let b = account("b", 50, &[("s0", 40)], false);
        // c: acknowledged 20 by s1, which was killed and restored from an older checkpoint holding 15.
        let c = account("c", 20, &[("s1", 20)], true);
        let shards = [holding("s0", &[("a", 60), ("b", 45)], 0), holding("s1", &[("a", 32), ("c", 15), ("z", 7)], 1)];
        let r = reconcile(&[a, b, c], &shards);
        assert_eq!(r.unexplained, 0, "{r}");
        assert_eq!((r.cut_held, r.held_after_last_report, r.lost_with_killed_shards), (2, 5, 5));
        assert_eq!((r.queued_at_last_report, r.held_without_account, r.final_writers), (10, 7, 2));
        assert_eq!((r.generated, r.acknowledged, r.held), (170, 150, 152));
    }

    #[test]
    fn missing_rows_double_stores_and_unbalanced_books_are_unexplained() {
        // s0 never crashed but holds 5 fewer rows of a than it acknowledged.
        let a = account("a", 10, &[("s0", 10)], true);
        // b stopped with nothing cut, yet s0 holds 3 rows more than it acknowledged (stored twice).
        let b = account("b", 10, &[("s0", 10)], true);
        // c's final account does not add up: 10 generated, 7 accounted for.
        let c = account("c", 10, &[("s0", 7)], true);
        let shards = [holding("s0", &[("a", 5), ("b", 13), ("c", 7)], 0)];
        let r = reconcile(&[a, b, c], &shards);
        assert_eq!(r.unexplained, 5 + 3 + 3, "{r}");
        assert_eq!(r.problems.len(), 3, "{:?}", r.problems);
        // An unreachable shard leaves its rows unverified, not missing.
        let away = Holding { shard: "s0".into(), ..Default::default() };
        let r = reconcile(&[account("a", 10, &[("s0", 10)], true)], &[away]);
        assert_eq!((r.unexplained, r.unverified), (0, 10));
    }

    #[test]
    fn the_newest_account_wins_and_a_final_one_stays() {
        let accounts = Accounts::default();
        accounts.record(account("a", 10, &[], false));
        accounts.record(account("a", 5, &[], false));
        assert_eq!(accounts.snapshot()[0].generated, 10, "an older report arriving late is ignored");
        accounts.record(account("a", 12, &[], true));
        accounts.record(account("a", 30, &[], false));
        let kept = &accounts.snapshot()[0];
        assert!(kept.complete && kept.generated == 12, "{kept:?}");
        let bad = pb::WriterAccount { writer: "a".into(), generated: 3, dropped_outbox: 4, ..Default::default() };
        assert!(validate(&bad).unwrap_err().contains("more than"), "outcomes above generated are refused");
        assert!(validate(&pb::WriterAccount::default()).is_err(), "a writer id is required");
    }
}
