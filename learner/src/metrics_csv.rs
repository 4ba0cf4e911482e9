//! `metrics.csv`: one schema ([`metrics_columns`]) for its header, its writer ([`MetricsWriter`]) and every
//! reader ([`MetricsTable`], by column name).

use genepi_proto::pb::EvaluationReport;
use std::io::Write;
use std::path::Path;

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
    pub replay_size: u64,
    /// Mean losses since the previous row.
    pub critic_loss: Option<f32>,
    /// See `critic_loss`.
    pub actor_loss: Option<f32>,
    /// Mean Q since the previous row.
    pub q_mean: Option<f32>,
    /// The evaluation round that ended here, if one did.
    pub eval: Option<EvaluationReport>,
}

/// Followers of the heterogeneity road whose mean evaluated risk an evaluation round reports (every
/// vehicle behind the first): one `eval/follower_risk/<k>` column each, k = 1 … this.
pub const FOLLOWERS: usize = genepi_sim::scenario::HETEROGENEITY_RISK.len() - 1;

/// The columns of `metrics.csv`, in order: one `eval/follower_risk/<k>` per follower where the list has
/// `eval/follower_risk`. The writer, the header and every reader ([`MetricsTable`]) go by this list.
pub fn metrics_columns() -> Vec<String> {
    const BEFORE: [&str; 14] = [
        "wall_time_s",
        "learner_step",
        "decisions",
        "replay_size",
        "losses/critic",
        "losses/actor",
        "losses/q_mean",
        "eval/policy_version",
        "eval/learner_step",
        "eval/mean_score",
        "eval/worst_score",
        "eval/collisions",
        "eval/passed",
        "eval/free_road_slope",
    ];
    const AFTER: [&str; 6] = [
        "eval/discriminated",
        "eval/probe_braked_share",
        "eval/probe_violation_share",
        "eval/probe_free_road_share",
        "eval/drive_collisions",
        "eval/qualified",
    ];
    let followers = (1..=FOLLOWERS).map(|k| format!("eval/follower_risk/{k}"));
    BEFORE.iter().map(|c| c.to_string()).chain(followers).chain(AFTER.iter().map(|c| c.to_string())).collect()
}

/// `metrics.csv` read back, its cells looked up by column name (a file written by an older genepi with
/// other columns still reads: a column it lacks is `None`).
#[derive(Debug, Clone, Default)]
pub struct MetricsTable {
    columns: Vec<String>,
    rows: Vec<Vec<String>>,
}

impl MetricsTable {
    /// Parses the text of a `metrics.csv` (header line, then rows; blank lines skipped).
    pub fn parse(text: &str) -> Self {
        let mut lines = text.lines().filter(|l| !l.trim().is_empty());
        let columns = lines.next().map(|h| h.split(',').map(str::to_owned).collect()).unwrap_or_default();
        let rows = lines.map(|l| l.split(',').map(str::to_owned).collect()).collect();
        Self { columns, rows }
    }

    /// Reads and parses `path`.
    pub fn read(path: &Path) -> std::io::Result<Self> {
        Ok(Self::parse(&std::fs::read_to_string(path)?))
    }

    /// Rows below the header.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// Whether it holds no row.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// The column `name`, one cell per row (`None` where empty or not a `T`); `None` when the file has
    /// no such column.
    pub fn column<T: std::str::FromStr>(&self, name: &str) -> Option<Vec<Option<T>>> {
        let k = self.columns.iter().position(|c| c == name)?;
        Some(self.rows.iter().map(|r| r.get(k).and_then(|c| c.parse().ok())).collect())
    }

    /// The cell of column `name` in the last row.
    pub fn last<T: std::str::FromStr>(&self, name: &str) -> Option<T> {
        self.column(name)?.pop().flatten()
    }
}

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
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let mut out = std::io::BufWriter::new(std::fs::File::create(path)?);
        writeln!(out, "{}", metrics_columns().join(","))?;
        Ok(Self { out })
    }

    /// Opens an existing file to add rows (a resumed run), or creates it.
    pub fn append(path: &Path) -> std::io::Result<Self> {
        if !path.exists() {
            return Self::create(path);
        }
        let f = std::fs::OpenOptions::new().append(true).open(path)?;
        Ok(Self { out: std::io::BufWriter::new(f) })
    }

    /// Writes one row.
    pub fn row(&mut self, r: &MetricsRow) -> std::io::Result<()> {
        let e = r.eval.as_ref();
        // One cell per follower: its mean risk, empty when it had no leader or the round had no check.
        let risk: Vec<String> = (0..FOLLOWERS)
            .map(|k| {
                let v = e.and_then(|e| e.follower_mean_risk.get(k)).filter(|v| v.is_finite());
                cell(v.map(|v| format!("{v:.3}")))
            })
            .collect();
        writeln!(
            self.out,
            "{:.3},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.wall_time_s,
            r.learner_step,
            r.decisions,
            r.replay_size,
            cell(r.critic_loss.map(|v| format!("{v:.5}"))),
            cell(r.actor_loss.map(|v| format!("{v:.5}"))),
            cell(r.q_mean.map(|v| format!("{v:.4}"))),
            cell(e.map(|e| e.policy_version)),
            cell(e.map(|e| e.learner_step)),
            cell(e.map(|e| format!("{:.4}", e.mean_score))),
            cell(e.map(|e| format!("{:.4}", e.worst_score))),
            cell(e.map(|e| e.collisions)),
            cell(e.map(|e| e.passed)),
            cell(e.and_then(|e| e.free_road_slope).map(|s| format!("{s:.3}"))),
            risk.join(","),
            cell(e.and_then(|e| e.discriminated)),
            cell(e.and_then(|e| e.probe_braked_share).map(|v| format!("{v:.4}"))),
            cell(e.and_then(|e| e.probe_violation_share).map(|v| format!("{v:.4}"))),
            cell(e.and_then(|e| e.probe_free_road_share).map(|v| format!("{v:.4}"))),
            cell(e.and_then(|e| e.drive_collisions)),
            cell(e.and_then(|e| e.qualified)),
        )
    }

    /// Flushes the file.
    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_rows_have_one_cell_per_column_and_per_follower() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let mut w = MetricsWriter::create(&path).unwrap();
        w.row(&MetricsRow::default()).unwrap();
        let ev = EvaluationReport { follower_mean_risk: vec![1.9, f32::NAN, 1.7, 1.6], ..Default::default() };
        w.row(&MetricsRow { eval: Some(ev), ..Default::default() }).unwrap();
        w.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let rows: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
        assert!(rows.iter().all(|r| r.len() == rows[0].len()), "{text}");
        let col = |name: &str| rows[0].iter().position(|c| *c == name).unwrap();
        let risks: Vec<&str> = (1..=FOLLOWERS).map(|k| rows[2][col(&format!("eval/follower_risk/{k}"))]).collect();
        assert_eq!(risks, ["1.900", "", "1.700", "1.600"], "a follower without a leader is an empty cell");
        assert!((1..=FOLLOWERS).all(|k| rows[1][col(&format!("eval/follower_risk/{k}"))].is_empty()));
        // Read back by name.
        let table = MetricsTable::read(&path).unwrap();
        assert_eq!(table.len(), 2);
        assert_eq!(rows[0].len(), metrics_columns().len());
        assert_eq!(table.column::<f32>("eval/follower_risk/1"), Some(vec![None, Some(1.9)]));
        assert_eq!(table.last::<u64>("learner_step"), Some(0));
        assert_eq!(table.column::<f32>("no/such/column"), None);
    }
}
