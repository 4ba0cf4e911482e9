//! `summary.json`: how a run stands and why it stopped ([`Summary`], [`StopReason`]).

use genepi_policy::Sharing;
use genepi_policy::build::BuildInfo;
use genepi_proto::Milestone;
use genepi_proto::pb::EvaluationReport;
use serde::{Deserialize, Serialize};
use std::path::Path;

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

#[cfg(test)]
mod tests {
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
