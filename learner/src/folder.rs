//! The run folder a learner writes: `config.toml`; `metrics.csv`, a row every second and one per
//! evaluation round, each flushed so that a killed learner leaves its rows, and the same figures (with
//! episode returns and rates) as TensorBoard events; the policy of each
//! milestone as it is reached; and at the end `policy.safetensors` (the policy the run is for),
//! `policy-final.safetensors` and `summary.json`. `accounting.json` is rewritten with every row: the
//! transitions' accounting ([`crate::accounting`]). A fresh run's folder name is [`fresh_run_dir`].

use crate::accounting::{Account, Holding, Ledger};
use crate::error::{Error, Result};
use crate::metrics_csv::{MetricsRow, MetricsTable, MetricsWriter};
use crate::shared::{EpisodeSums, LearnerShared};
use crate::summary::Summary;
use crate::tensorboard::EventWriter;
use genepi_policy::{PolicySet, Sharing};
use genepi_proto::{Milestone, pb};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::time::{SystemTime, UNIX_EPOCH};

/// `<root>/<UTC date-time>-<agents>a-<sharing>-s<seed>`, made unique with a suffix if it exists.
pub fn fresh_run_dir(root: &Path, agents: usize, sharing: Sharing, seed: u64) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let base = format!("{}-{agents}a-{sharing}-s{seed}", utc_stamp(secs));
    let mut dir = root.join(&base);
    let mut k = 1;
    while dir.exists() {
        k += 1;
        dir = root.join(format!("{base}-{k}"));
    }
    dir
}

/// `YYYYmmdd-HHMMSS` of a Unix time, UTC (civil-from-days, Howard Hinnant's algorithm).
pub fn utc_stamp(secs: u64) -> String {
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// The accounting of the run's transitions in its folder ([`crate::accounting`]).
pub const ACCOUNTING: &str = "accounting.json";

/// The accounts an earlier life of this run wrote in `dir` (none when it wrote none).
pub fn previous_accounts(dir: &Path) -> Vec<Account> {
    Ledger::read(&dir.join(ACCOUNTING)).map(|l| l.writers).unwrap_or_default()
}

/// `policy-<milestone>.safetensors` in `dir`: the policy that first reached `m`.
pub fn milestone_policy(dir: &Path, m: Milestone) -> PathBuf {
    dir.join(format!("policy-{m}.safetensors"))
}

/// Where a resumed learner's run left off in `dir`: its `summary.json` (milestones, their times and
/// versions, the clock and decisions) when the run wrote one and it is this run's; else a fresh summary
/// whose clock and decisions continue from the last row of `metrics.csv` (a learner that was killed).
pub fn previous_summary(dir: &Path, cfg: &crate::config::LearnerRoleConfig) -> Summary {
    let fresh = Summary::new(cfg.agents, cfg.sharing, cfg.seed);
    if let Ok(s) = Summary::read(&dir.join("summary.json"))
        && (s.agents, s.sharing.as_str(), s.seed) == (fresh.agents, fresh.sharing.as_str(), fresh.seed)
    {
        return Summary { build: fresh.build, ..s };
    }
    let metrics = MetricsTable::read(&dir.join("metrics.csv")).unwrap_or_default();
    let wall_time_s = metrics.last::<f64>("wall_time_s").unwrap_or(0.0);
    let decisions = metrics.last::<u64>("decisions").unwrap_or(0);
    Summary { wall_time_s, decisions, ..fresh }
}

/// An open run folder.
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    metrics: MetricsWriter,
    metrics_path: PathBuf,
    events: EventWriter,
    /// Wall time, learner step and decisions of the previous row (for the rates of the events).
    last: (f64, u64, u64),
}

impl RunFolder {
    /// Creates `dir` with `config.toml` and a fresh `metrics.csv` (appended to when `resume`).
    pub fn open(dir: &Path, config_toml: Option<&str>, resume: bool) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(Error::io(dir))?;
        if let Some(t) = config_toml {
            let path = dir.join("config.toml");
            std::fs::write(&path, t).map_err(Error::io(path))?;
        }
        let metrics_path = dir.join("metrics.csv");
        // A resumed learner continues its run's rows.
        let m = if resume { MetricsWriter::append(&metrics_path) } else { MetricsWriter::create(&metrics_path) };
        let metrics = m.map_err(Error::io(&metrics_path))?;
        let events = EventWriter::create(dir).map_err(Error::io(dir.join("events.out.tfevents.*")))?;
        Ok(Self { dir: dir.to_path_buf(), metrics, metrics_path, events, last: (0.0, 0, 0) })
    }

    /// Writes and flushes a metrics row: the learner's figures now, and the evaluation round `eval`.
    pub async fn row(&mut self, shared: &LearnerShared, eval: Option<pb::EvaluationReport>) -> Result<()> {
        let c = &shared.counters;
        let l = c.take_losses();
        let avg = |x: f64| (l.n > 0).then(|| (x / l.n as f64) as f32);
        let infos = shared.replay().info().await;
        let replay_size =
            infos.iter().filter_map(|(_, r)| r.as_ref().ok()).flat_map(|i| &i.tables).map(|t| t.size).sum();
        // The transitions' accounting, reconciled with what the shards hold now.
        let holdings = infos.iter().map(|(shard, info)| Holding::of(shard, info)).collect();
        let ledger = Ledger::new(c.elapsed_s(), shared.accounts.snapshot(), holdings);
        let path = self.dir.join(ACCOUNTING);
        ledger.write(&path).map_err(Error::io(&path))?;
        let row = MetricsRow {
            wall_time_s: c.elapsed_s(),
            learner_step: c.steps.load(Ordering::Relaxed),
            decisions: c.decisions.load(Ordering::Relaxed),
            replay_size,
            critic_loss: avg(l.critic),
            actor_loss: avg(l.actor),
            q_mean: avg(l.q),
            eval,
        };
        self.metrics.row(&row).map_err(Error::io(&self.metrics_path))?;
        self.metrics.flush().map_err(Error::io(&self.metrics_path))?;
        let episodes = c.take_episodes();
        self.scalars(&row, &episodes)
    }

    /// The row's figures as TensorBoard scalars at its learner step.
    fn scalars(&mut self, row: &MetricsRow, ep: &EpisodeSums) -> Result<()> {
        let (t0, s0, d0) = std::mem::replace(&mut self.last, (row.wall_time_s, row.learner_step, row.decisions));
        let dt = row.wall_time_s - t0;
        let rate = |now: u64, before: u64| if dt > 0.0 { now.saturating_sub(before) as f64 / dt } else { f64::NAN };
        let opt = |v: Option<f32>| v.map_or(f64::NAN, f64::from);
        let mean = |sum: f64, n: u64| if n > 0 { sum / n as f64 } else { f64::NAN };
        let mut v: Vec<(String, f64)> = vec![
            ("losses/critic".into(), opt(row.critic_loss)),
            ("losses/actor".into(), opt(row.actor_loss)),
            ("losses/q_mean".into(), opt(row.q_mean)),
            ("learner/steps_per_second".into(), rate(row.learner_step, s0)),
            ("actors/decisions_per_second".into(), rate(row.decisions, d0)),
            ("replay/size".into(), row.replay_size as f64),
        ];
        if ep.episodes > 0 {
            v.extend([
                ("episodes/return_mean".into(), mean(ep.returns, ep.finished)),
                ("episodes/score_mean".into(), mean(ep.scores, ep.finished)),
                ("episodes/collisions_per_episode".into(), ep.collisions as f64 / ep.episodes as f64),
                ("episodes/count".into(), ep.episodes as f64),
            ]);
        }
        if let Some(e) = &row.eval {
            let flag = |b: Option<bool>| b.map_or(f64::NAN, |b| f64::from(u8::from(b)));
            v.extend([
                ("eval/mean_score".into(), f64::from(e.mean_score)),
                ("eval/worst_score".into(), f64::from(e.worst_score)),
                ("eval/collisions".into(), f64::from(e.collisions)),
                ("eval/passed".into(), flag(Some(e.passed))),
                ("eval/free_road_slope".into(), opt(e.free_road_slope)),
                ("eval/discriminated".into(), flag(e.discriminated)),
                ("eval/probe_braked_share".into(), opt(e.probe_braked_share)),
                ("eval/probe_violation_share".into(), opt(e.probe_violation_share)),
                ("eval/drive_collisions".into(), e.drive_collisions.map_or(f64::NAN, f64::from)),
                ("eval/qualified".into(), flag(e.qualified)),
            ]);
            for (k, r) in e.follower_mean_risk.iter().enumerate() {
                v.push((format!("eval/follower_risk/{}", k + 1), f64::from(*r)));
            }
        }
        let tags: Vec<(&str, f64)> = v.iter().map(|(t, x)| (t.as_str(), *x)).collect();
        let path = self.events.path().to_path_buf();
        self.events.scalars(row.learner_step, &tags).map_err(Error::io(path))
    }

    /// Keeps the policy an evaluation round carries for each milestone it reached first, as
    /// `policy-<milestone>.safetensors`. Only the three milestone names make file names (a report is
    /// client input).
    pub fn keep_milestones(&self, ev: &pb::EvaluationReport) -> Result<()> {
        if ev.milestone_policy.is_empty() {
            return Ok(());
        }
        for m in ev.milestones.iter().filter_map(|m| Milestone::from_name(m)) {
            let path = milestone_policy(&self.dir, m);
            std::fs::write(&path, &ev.milestone_policy).map_err(Error::io(&path))?;
            tracing::info!(milestone = %m, version = ev.policy_version, path = %path.display(), "milestone policy kept");
        }
        Ok(())
    }

    /// The end of the run: `policy.safetensors` is the exact version that passed the highest milestone the
    /// run reached (qualified, discriminated, converged; whatever it stopped for: a run that ends at its
    /// time limit after discriminating leaves the discriminated weights, not what training drifted to since),
    /// else the final one; the final weights are always kept as `policy-final.safetensors`. Then
    /// `summary.json`.
    pub fn finish(&self, final_set: Option<&PolicySet>, summary: &Summary) -> Result<()> {
        let policy = self.dir.join("policy.safetensors");
        let highest = Milestone::ALL.into_iter().rev().map(|m| milestone_policy(&self.dir, m)).find(|p| p.is_file());
        if let Some(set) = final_set {
            let bytes = set.to_bytes()?;
            let last = self.dir.join("policy-final.safetensors");
            std::fs::write(&last, &bytes).map_err(Error::io(last))?;
            if highest.is_none() {
                std::fs::write(&policy, &bytes).map_err(Error::io(&policy))?;
            }
        }
        if let Some(kept) = highest {
            std::fs::copy(&kept, &policy).map_err(Error::io(&kept))?;
        }
        self.write_summary(summary)
    }

    /// Writes `summary.json`: at the end, and each time a milestone is reached, so that a learner
    /// killed later resumes with its milestones ([`previous_summary`]).
    pub fn write_summary(&self, summary: &Summary) -> Result<()> {
        let file = self.dir.join("summary.json");
        summary.write(&file).map_err(Error::io(file))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stamps() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(1_797_130_000), "20261213-024640");
        assert_eq!(utc_stamp(951_782_400), "20000229-000000");
    }
}
