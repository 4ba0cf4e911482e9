//! The run folder a learner writes: `config.toml`; `metrics.csv`, a row every second and one per
//! evaluation round, each flushed so that a killed learner leaves its rows; the policy of each
//! milestone as it is reached; and at the end `policy.safetensors` (the policy the run is for),
//! `policy-final.safetensors` and `summary.json`.

use crate::error::{Error, Result};
use crate::run::{MetricsRow, MetricsWriter, Summary};
use crate::service::LearnerShared;
use genepi_policy::PolicySet;
use genepi_proto::pb;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

pub use crate::reports::MILESTONES;

/// An open run folder.
#[derive(Debug)]
pub struct RunFolder {
    dir: PathBuf,
    metrics: MetricsWriter,
    metrics_path: PathBuf,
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
        Ok(Self { dir: dir.to_path_buf(), metrics: m.map_err(Error::io(&metrics_path))?, metrics_path })
    }

    /// Writes and flushes a metrics row: the learner's figures now, and the evaluation round `eval`.
    pub async fn row(&mut self, shared: &LearnerShared, eval: Option<pb::EvaluationReport>) -> Result<()> {
        let c = &shared.counters;
        let l = c.take_losses();
        let avg = |x: f64| (l.n > 0).then(|| (x / l.n as f64) as f32);
        let replay_size = shared
            .replay()
            .info()
            .await
            .into_iter()
            .filter_map(|(_, r)| r.ok())
            .flat_map(|i| i.tables)
            .map(|t| t.size)
            .sum();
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
        self.metrics.flush().map_err(Error::io(&self.metrics_path))
    }

    /// Keeps the policy an evaluation round carries for each milestone it reached first, as
    /// `policy-<milestone>.safetensors`. Only the three milestone names make file names (a report is
    /// client input).
    pub fn keep_milestones(&self, ev: &pb::EvaluationReport) -> Result<()> {
        if ev.milestone_policy.is_empty() {
            return Ok(());
        }
        for m in ev.milestones.iter().filter(|m| MILESTONES.contains(&m.as_str())) {
            let path = self.dir.join(format!("policy-{m}.safetensors"));
            std::fs::write(&path, &ev.milestone_policy).map_err(Error::io(&path))?;
            tracing::info!(milestone = %m, version = ev.policy_version, path = %path.display(), "milestone policy kept");
        }
        Ok(())
    }

    /// The end of the run: `policy.safetensors` is the exact version that passed the milestone it
    /// stopped at, else the final one (also kept as `policy-final.safetensors`); then `summary.json`.
    pub fn finish(&self, final_set: Option<&PolicySet>, stopped_by: &str, summary: &Summary) -> Result<()> {
        let policy = self.dir.join("policy.safetensors");
        let kept = self.dir.join(format!("policy-{stopped_by}.safetensors"));
        if let Some(set) = final_set {
            let bytes = set.to_bytes()?;
            let last = self.dir.join("policy-final.safetensors");
            std::fs::write(&last, &bytes).map_err(Error::io(last))?;
            if !kept.is_file() {
                std::fs::write(&policy, &bytes).map_err(Error::io(&policy))?;
            }
        }
        if kept.is_file() {
            std::fs::copy(&kept, &policy).map_err(Error::io(&kept))?;
        }
        let file = self.dir.join("summary.json");
        summary.write(&file).map_err(Error::io(file))
    }
}
