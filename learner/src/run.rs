//! The run folder: `config.toml`, `metrics.csv`, `policy.safetensors`, `summary.json`.

use crate::config::Config;
use crate::train::EvalEvent;
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// What a run reached, written as `summary.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Learning agents.
    pub agents: usize,
    /// `shared` or `individual`.
    pub sharing: String,
    /// The run's seed.
    pub seed: u64,
    /// A round passed (ROAD.md).
    pub converged: bool,
    /// Wall-clock seconds from the start of training to the end of the first passing round.
    pub time_to_convergence_s: Option<f64>,
    /// Learner steps of the weights that first passed.
    pub steps_to_convergence: Option<u64>,
    /// Wall-clock seconds to the end of the first round that also discriminated.
    pub time_to_discrimination_s: Option<f64>,
    /// Learner steps of the weights that first discriminated.
    pub steps_to_discrimination: Option<u64>,
    /// Learner steps at the end.
    pub learner_steps: u64,
    /// Agent decisions at the end.
    pub decisions: u64,
    /// Seconds the run took.
    pub wall_time_s: f64,
    /// Evaluation rounds run.
    pub rounds: u64,
    /// Mean agent score of the last round.
    pub last_mean_score: Option<f32>,
    /// Worst agent score of the last round.
    pub last_worst_score: Option<f32>,
    /// Collisions of the last round.
    pub last_collisions: Option<u32>,
    /// Free-road slope of the last discrimination check.
    pub last_free_road_slope: Option<f32>,
    /// `converged`, `discriminated`, `time_limit` or `error`.
    pub stopped_by: String,
}

impl Summary {
    /// An empty summary of a run of `cfg`.
    pub fn new(cfg: &Config) -> Self {
        Self { agents: cfg.run.agents, sharing: cfg.run.sharing.to_string(), seed: cfg.run.seed, ..Default::default() }
    }

    /// Takes an evaluation round into account.
    pub fn record(&mut self, ev: &EvalEvent) {
        self.rounds += 1;
        self.last_mean_score = Some(ev.round.mean_score);
        self.last_worst_score = Some(ev.round.worst_score);
        self.last_collisions = Some(ev.round.collisions);
        if ev.round.passed && !self.converged {
            self.converged = true;
            self.time_to_convergence_s = Some(ev.wall_s);
            self.steps_to_convergence = Some(ev.learner_step);
        }
        if let Some(d) = &ev.discrimination {
            self.last_free_road_slope = d.slope;
            if d.passed && self.time_to_discrimination_s.is_none() {
                self.time_to_discrimination_s = Some(ev.wall_s);
                self.steps_to_discrimination = Some(ev.learner_step);
            }
        }
    }

    /// Final totals.
    pub fn finish(&mut self, stopped_by: &str, wall_s: f64, (steps, decisions): &(u64, u64)) {
        self.stopped_by = stopped_by.to_owned();
        self.wall_time_s = wall_s;
        self.learner_steps = *steps;
        self.decisions = *decisions;
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        std::fs::write(path, serde_json::to_string_pretty(self)? + "\n")
            .with_context(|| format!("writing {}", path.display()))
    }

    /// Reads a `summary.json`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

/// One line of `metrics.csv`.
#[derive(Debug, Clone, Default)]
pub struct MetricsRow {
    /// Seconds since the start.
    pub wall_time_s: f64,
    /// Learner steps.
    pub learner_step: u64,
    /// Agent decisions.
    pub decisions: u64,
    /// Items in replay.
    pub replay_size: usize,
    /// Mean losses since the previous row.
    pub critic_loss: Option<f32>,
    /// See `critic_loss`.
    pub actor_loss: Option<f32>,
    /// Mean Q since the previous row.
    pub q_mean: Option<f32>,
    /// The evaluation round that ended here, if one did.
    pub eval: Option<EvalEvent>,
}

/// Column names of `metrics.csv`.
pub const METRICS_HEADER: &str = "wall_time_s,learner_step,decisions,replay_size,losses/critic,losses/actor,losses/q_mean,\
eval/policy_version,eval/learner_step,eval/mean_score,eval/worst_score,eval/collisions,eval/passed,\
eval/free_road_slope,eval/follower_risk,eval/discriminated";

/// Appends rows to `metrics.csv`.
#[derive(Debug)]
pub struct MetricsWriter {
    out: std::io::BufWriter<std::fs::File>,
}

fn cell<T: std::fmt::Display>(x: Option<T>) -> String {
    x.map_or_else(String::new, |v| v.to_string())
}

impl MetricsWriter {
    /// Creates the file with its header.
    pub fn create(path: &Path) -> Result<Self> {
        let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut out = std::io::BufWriter::new(f);
        writeln!(out, "{METRICS_HEADER}")?;
        Ok(Self { out })
    }

    /// Writes one row.
    pub fn row(&mut self, r: &MetricsRow) -> Result<()> {
        let e = r.eval.as_ref();
        let d = e.and_then(|e| e.discrimination.as_ref());
        let risk = d.map(|d| {
            d.follower_mean_risk
                .iter()
                .map(|r| r.map_or("-".to_owned(), |v| format!("{v:.3}")))
                .collect::<Vec<_>>()
                .join(" ")
        });
        writeln!(
            self.out,
            "{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.wall_time_s,
            r.learner_step,
            r.decisions,
            r.replay_size,
            cell(r.critic_loss.map(|v| format!("{v:.5}"))),
            cell(r.actor_loss.map(|v| format!("{v:.5}"))),
            cell(r.q_mean.map(|v| format!("{v:.4}"))),
            cell(e.map(|e| e.version)),
            cell(e.map(|e| e.learner_step)),
            cell(e.map(|e| format!("{:.4}", e.round.mean_score))),
            cell(e.map(|e| format!("{:.4}", e.round.worst_score))),
            cell(e.map(|e| e.round.collisions)),
            cell(e.map(|e| e.round.passed)),
            cell(d.and_then(|d| d.slope).map(|s| format!("{s:.3}"))),
            cell(risk),
            cell(d.map(|d| d.passed)),
        )?;
        Ok(())
    }

    /// Flushes the file.
    pub fn flush(&mut self) -> Result<()> {
        Ok(self.out.flush()?)
    }
}

/// `runs/<UTC date-time>-<agents>a-<sharing>-s<seed>`, made unique with a suffix if it exists.
pub fn fresh_run_dir(root: &Path, cfg: &Config) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let base = format!("{}-{}a-{}-s{}", utc_stamp(secs), cfg.run.agents, cfg.run.sharing, cfg.run.seed);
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
