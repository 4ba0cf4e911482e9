//! The run folder: `config.toml`, `metrics.csv`, `policy.safetensors`, `summary.json`.

use genepi_policy::Sharing;
use genepi_policy::build::BuildInfo;
use genepi_proto::Milestone;
use genepi_proto::pb::EvaluationReport;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

/// Why a run stopped, as `summary.json`'s `stopped_by` names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// Its first round to reach the milestone the run was for.
    Reached(Milestone),
    /// The wall-clock limit.
    TimeLimit,
    /// Asked to stop (Ctrl-C, SIGTERM, a supervisor).
    Shutdown,
    /// A role or the learner thread failed.
    Error,
}

impl StopReason {
    /// Its name: the milestone's, `time_limit`, `shutdown` or `error`.
    pub fn name(self) -> &'static str {
        match self {
            StopReason::Reached(m) => m.name(),
            StopReason::TimeLimit => "time_limit",
            StopReason::Shutdown => "shutdown",
            StopReason::Error => "error",
        }
    }

    /// The reason called `name`, if one is.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "time_limit" => Some(StopReason::TimeLimit),
            "shutdown" => Some(StopReason::Shutdown),
            "error" => Some(StopReason::Error),
            m => Milestone::from_name(m).map(StopReason::Reached),
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// `stopped_by` in `summary.json`: the reason's name, or `""` while the run goes on.
mod stop_reason_text {
    use super::StopReason;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(r: &Option<StopReason>, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(r.map_or("", StopReason::name))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<StopReason>, D::Error> {
        let text = String::deserialize(d)?;
        if text.is_empty() {
            return Ok(None);
        }
        StopReason::from_name(&text)
            .map(Some)
            .ok_or_else(|| serde::de::Error::custom(format!("stopped_by: `{text}` is not a stop reason")))
    }
}

/// What a run reached, written as `summary.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Learning agents.
    pub agents: usize,
    /// `shared` or `individual`.
    pub sharing: String,
    /// The run's seed.
    pub seed: u64,
    /// A round passed (docs/ROAD.md).
    pub converged: bool,
    /// Wall-clock seconds from the start of training to the end of the first passing round.
    pub time_to_convergence_s: Option<f64>,
    /// Learner steps of the weights that first passed.
    pub steps_to_convergence: Option<u64>,
    /// Wall-clock seconds to the end of the first round that also discriminated.
    pub time_to_discrimination_s: Option<f64>,
    /// Learner steps of the weights that first discriminated.
    pub steps_to_discrimination: Option<u64>,
    /// Wall-clock seconds to the end of the first round that qualified (converged, discriminates and
    /// passed the driving test, docs/ROAD.md).
    #[serde(default)]
    pub time_to_qualification_s: Option<f64>,
    /// Learner steps of the weights that first qualified.
    #[serde(default)]
    pub steps_to_qualification: Option<u64>,
    /// Policy versions that first reached each milestone (`converged`, `discriminated`, `qualified`),
    /// kept in the run folder as `policy-<milestone>.safetensors`.
    #[serde(default)]
    pub milestone_versions: std::collections::BTreeMap<Milestone, u64>,
    /// Learner steps at the end.
    pub learner_steps: u64,
    /// Agent decisions at the end.
    pub decisions: u64,
    /// Share of the training decisions (this learner's life) whose action the safety envelope lowered.
    #[serde(default)]
    pub envelope_share: Option<f64>,
    /// Seconds the run took.
    pub wall_time_s: f64,
    /// Seconds the learner thread waited for sampled batches (the replay filling, or the rate limiter
    /// holding it to the actors' pace).
    #[serde(default)]
    pub learner_sample_wait_s: Option<f64>,
    /// Threads of the learner's step.
    #[serde(default)]
    pub learner_threads: Option<usize>,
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
    /// Share of dangerous probes braked in the last driving test.
    #[serde(default)]
    pub last_probe_braked_share: Option<f32>,
    /// Share of monotonicity pairs violated in the last driving test.
    #[serde(default)]
    pub last_probe_violation_share: Option<f32>,
    /// Collisions in the closed-loop cases of the last driving test that ran them.
    #[serde(default)]
    pub last_drive_collisions: Option<u32>,
    /// Why the run stopped (`converged`, `discriminated`, `qualified`, `time_limit`, `shutdown` or
    /// `error`); none (an empty string in the file) while it runs.
    #[serde(with = "stop_reason_text")]
    pub stopped_by: Option<StopReason>,
    /// The genepi version and git commit of the learner that wrote it.
    #[serde(default, flatten)]
    pub build: Option<BuildInfo>,
}

impl Summary {
    /// An empty summary of a run.
    pub fn new(agents: usize, sharing: Sharing, seed: u64) -> Self {
        Self { agents, sharing: sharing.to_string(), seed, build: Some(BuildInfo::current()), ..Default::default() }
    }

    /// Takes an evaluation round into account (its `wall_time_s` on the run's clock).
    pub fn record(&mut self, ev: &EvaluationReport) {
        self.rounds += 1;
        self.last_mean_score = Some(ev.mean_score);
        self.last_worst_score = Some(ev.worst_score);
        self.last_collisions = Some(ev.collisions);
        if ev.passed && !self.converged {
            self.converged = true;
            self.time_to_convergence_s = Some(ev.wall_time_s);
            self.steps_to_convergence = Some(ev.learner_step);
        }
        if ev.free_road_slope.is_some() {
            self.last_free_road_slope = ev.free_road_slope;
        }
        if ev.discriminated == Some(true) && self.time_to_discrimination_s.is_none() {
            self.time_to_discrimination_s = Some(ev.wall_time_s);
            self.steps_to_discrimination = Some(ev.learner_step);
        }
        if ev.probe_braked_share.is_some() {
            self.last_probe_braked_share = ev.probe_braked_share;
            self.last_probe_violation_share = ev.probe_violation_share;
        }
        if ev.drive_collisions.is_some() {
            self.last_drive_collisions = ev.drive_collisions;
        }
        if ev.qualified == Some(true) && self.time_to_qualification_s.is_none() {
            self.time_to_qualification_s = Some(ev.wall_time_s);
            self.steps_to_qualification = Some(ev.learner_step);
        }
        for m in ev.milestones.iter().filter_map(|m| Milestone::from_name(m)) {
            self.milestone_versions.entry(m).or_insert(ev.policy_version);
        }
    }

    /// Whether the run has reached `milestone`.
    pub fn reached(&self, milestone: Milestone) -> bool {
        match milestone {
            Milestone::Converged => self.converged,
            Milestone::Discriminated => self.time_to_discrimination_s.is_some(),
            Milestone::Qualified => self.time_to_qualification_s.is_some(),
        }
    }

    /// The furthest milestone reached, if any.
    pub fn furthest(&self) -> Option<Milestone> {
        Milestone::ALL.into_iter().rev().find(|&m| self.reached(m))
    }

    /// Final totals.
    pub fn finish(
        &mut self,
        stopped_by: StopReason,
        wall_s: f64,
        steps: u64,
        decisions: u64,
        envelope_share: Option<f64>,
    ) {
        self.envelope_share = envelope_share;
        self.stopped_by = Some(stopped_by);
        self.progress(wall_s, steps, decisions);
    }

    /// Where a run that goes on stands: its clock, learner steps and decisions (`stopped_by` stays unset).
    pub fn progress(&mut self, wall_s: f64, steps: u64, decisions: u64) {
        self.wall_time_s = wall_s;
        self.learner_steps = steps;
        self.decisions = decisions;
    }

    /// Writes it as pretty JSON.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        std::fs::write(path, serde_json::to_string_pretty(self).map_err(std::io::Error::other)? + "\n")
    }

    /// Reads a `summary.json`.
    pub fn read(path: &Path) -> std::io::Result<Self> {
        serde_json::from_str(&std::fs::read_to_string(path)?).map_err(std::io::Error::other)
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

#[cfg(test)]
mod stop_reason_tests {
    use super::*;

    #[test]
    fn stop_reasons_keep_their_names_in_summary_json() {
        let mut s = Summary::new(3, Sharing::Shared, 1);
        let running = serde_json::to_value(&s).unwrap();
        assert_eq!(running["stopped_by"], "");
        for r in [
            StopReason::Reached(Milestone::Qualified),
            StopReason::Reached(Milestone::Converged),
            StopReason::TimeLimit,
            StopReason::Shutdown,
            StopReason::Error,
        ] {
            s.finish(r, 1.0, 2, 3, None);
            let v = serde_json::to_value(&s).unwrap();
            assert_eq!(v["stopped_by"], r.name());
            assert_eq!(serde_json::from_value::<Summary>(v).unwrap().stopped_by, Some(r));
        }
        let mut v = serde_json::to_value(&s).unwrap();
        v["stopped_by"] = "tired".into();
        assert!(serde_json::from_value::<Summary>(v).unwrap_err().to_string().contains("`tired` is not a stop reason"));
        s.milestone_versions.insert(Milestone::Discriminated, 7);
        assert_eq!(serde_json::to_value(&s).unwrap()["milestone_versions"]["discriminated"], 7);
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

    #[test]
    fn stamps() {
        assert_eq!(utc_stamp(0), "19700101-000000");
        assert_eq!(utc_stamp(1_797_130_000), "20261213-024640");
        assert_eq!(utc_stamp(951_782_400), "20000229-000000");
    }

    #[test]
    fn summary_records_the_first_passing_and_discriminating_rounds() {
        let mut s = Summary::new(10, Sharing::Shared, 1);
        let round = |t: f64, step: u64, passed: bool, disc: Option<bool>| EvaluationReport {
            wall_time_s: t,
            learner_step: step,
            passed,
            discriminated: disc,
            mean_score: 0.95,
            ..Default::default()
        };
        s.record(&round(1.0, 10, false, None));
        s.record(&round(5.0, 900, true, Some(false)));
        s.record(&round(10.0, 1800, false, Some(true)));
        s.record(&round(15.0, 2700, true, Some(true)));
        assert!(s.converged);
        assert_eq!((s.time_to_convergence_s, s.steps_to_convergence), (Some(5.0), Some(900)));
        assert_eq!((s.time_to_discrimination_s, s.steps_to_discrimination), (Some(10.0), Some(1800)));
        assert_eq!(s.rounds, 4);
        assert!(
            !s.reached(Milestone::Qualified) && s.reached(Milestone::Discriminated) && s.reached(Milestone::Converged)
        );
        assert_eq!(s.furthest(), Some(Milestone::Discriminated));
        let q = EvaluationReport {
            qualified: Some(true),
            milestones: vec!["qualified".into()],
            policy_version: 77,
            ..round(20.0, 3600, true, Some(true))
        };
        s.record(&q);
        s.record(&EvaluationReport { milestones: vec!["../../etc/x".into()], ..round(21.0, 3700, true, Some(true)) });
        assert_eq!(s.milestone_versions.len(), 1, "only the known milestone names count");
        assert_eq!((s.time_to_qualification_s, s.steps_to_qualification), (Some(20.0), Some(3600)));
        assert_eq!(s.milestone_versions.get(&Milestone::Qualified), Some(&77));
        assert!(s.reached(Milestone::Qualified));
    }
}
