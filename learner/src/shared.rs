//! What the learner's parts (the learner thread, the `Learner` and `Policy` services, the stop
//! decision and the run-folder writer) share, split by what it is: the [`ParameterHub`] (versioned
//! parameters out), the [`Counters`] (steps, decisions, waits, losses), the [`RunRecord`] (the summary,
//! the evaluations, the criteria, who reports) and the stop signal. [`LearnerShared`] holds one of each.

use crate::reports::{self, Criteria};
use crate::summary::Summary;
use genepi_policy::PolicySet;
use genepi_proto::pb;
use genepi_replay::ShardedClient;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Instant;
use tokio::sync::{mpsc, watch};

/// The wire snapshot of a policy set.
pub fn snapshot(set: &PolicySet) -> Result<pb::PolicySnapshot, genepi_policy::Error> {
    Ok(pb::PolicySnapshot {
        version: set.version,
        learner_step: set.learner_step,
        sharing: set.sharing().to_string(),
        policies: set.len() as u32,
        weights: set.to_bytes()?.into(),
    })
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

/// Versioned parameters out: the snapshot every parameter subscriber follows (latest only) and the set
/// the `Policy` service answers with.
#[derive(Debug)]
pub struct ParameterHub {
    snapshot: watch::Sender<Option<Arc<pb::PolicySnapshot>>>,
    policy: watch::Sender<Arc<PolicySet>>,
    version: AtomicU64,
}

impl ParameterHub {
    /// A hub holding `initial` (already versioned).
    pub fn new(initial: PolicySet) -> Result<Self, genepi_policy::Error> {
        let snap = snapshot(&initial)?;
        Ok(Self {
            version: AtomicU64::new(initial.version),
            snapshot: watch::channel(Some(Arc::new(snap))).0,
            policy: watch::channel(Arc::new(initial)).0,
        })
    }

    /// Publishes a new policy set (its version already set) to subscribers and the policy service.
    pub fn publish(&self, set: PolicySet) -> Result<(), genepi_policy::Error> {
        let snap = snapshot(&set)?;
        self.version.store(set.version, Ordering::Release);
        self.snapshot.send_replace(Some(Arc::new(snap)));
        self.policy.send_replace(Arc::new(set));
        Ok(())
    }

    /// The latest published version.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// The latest policy set, as the policy service sees it.
    pub fn policy(&self) -> watch::Receiver<Arc<PolicySet>> {
        self.policy.subscribe()
    }

    /// The latest wire snapshot, as parameter subscribers see it.
    pub fn snapshots(&self) -> watch::Receiver<Option<Arc<pb::PolicySnapshot>>> {
        self.snapshot.subscribe()
    }
}

/// Loss sums since the last read.
#[derive(Debug, Default, Clone, Copy)]
pub struct LossSums {
    /// Σ critic loss.
    pub critic: f64,
    /// Σ actor loss.
    pub actor: f64,
    /// Σ mean Q.
    pub q: f64,
    /// Steps summed.
    pub n: u64,
}

/// Training episodes reported since the last read (for the run folder's TensorBoard events).
#[derive(Debug, Default, Clone, Copy, PartialEq)]
pub struct EpisodeSums {
    /// Episodes.
    pub episodes: u64,
    /// Agents that finished their trip (left the road by the exit or by a crash).
    pub finished: u64,
    /// Σ over finished agents of their return (mean reward per decision × decisions).
    pub returns: f64,
    /// Σ over finished agents of their score (mean reward per decision).
    pub scores: f64,
    /// Collisions.
    pub collisions: u64,
}

impl EpisodeSums {
    /// Adds one episode's agents.
    pub fn add(&mut self, e: &pb::EpisodeMetrics) {
        self.episodes += 1;
        for a in &e.agents {
            self.collisions += a.collisions as u64;
            if (a.exited || a.collisions > 0) && a.decisions > 0 {
                self.finished += 1;
                self.returns += a.score as f64 * a.decisions as f64;
                self.scores += a.score as f64;
            }
        }
    }
}

#[derive(Debug)]
struct Rates {
    losses: LossSums,
    episodes: EpisodeSums,
    last_losses: Option<[f64; 3]>,
    mark: (Instant, u64),
    steps_per_second: f64,
}

/// What the learner has done, live.
#[derive(Debug)]
pub struct Counters {
    /// Learner steps.
    pub steps: AtomicU64,
    /// Agent decisions reported by actors.
    pub decisions: AtomicU64,
    /// Of those, the ones whose action the safety envelope lowered (this learner's life).
    pub enveloped: AtomicU64,
    /// Training episodes reported by actors.
    pub episodes: AtomicU64,
    /// Microseconds the learner thread waited for a sampled batch (an empty replay, or the rate
    /// limiter holding the learner back to the actors' pace).
    pub sample_wait_us: AtomicU64,
    start: Instant,
    /// Seconds of the run before this learner started (a resumed run continues its clock).
    offset_s: f64,
    rates: Mutex<Rates>,
}

impl Counters {
    /// Counters starting at learner step `steps`, their clock now.
    pub fn new(steps: u64) -> Self {
        Self::resumed(steps, 0.0, 0)
    }

    /// Counters of a run that already ran `elapsed_s` seconds and `decisions` decisions.
    pub fn resumed(steps: u64, elapsed_s: f64, decisions: u64) -> Self {
        let now = Instant::now();
        Self {
            steps: AtomicU64::new(steps),
            decisions: AtomicU64::new(decisions),
            enveloped: AtomicU64::new(0),
            episodes: AtomicU64::new(0),
            sample_wait_us: AtomicU64::new(0),
            start: now,
            offset_s: if elapsed_s.is_finite() { elapsed_s.max(0.0) } else { 0.0 },
            rates: Mutex::new(Rates {
                losses: LossSums::default(),
                episodes: EpisodeSums::default(),
                last_losses: None,
                mark: (now, steps),
                steps_per_second: 0.0,
            }),
        }
    }

    /// Seconds since the learner started.
    pub fn elapsed_s(&self) -> f64 {
        self.offset_s + self.start.elapsed().as_secs_f64()
    }

    /// Adds one step's losses.
    pub fn add_losses(&self, critic: f32, actor: f32, q: f32) {
        let l = &mut lock(&self.rates).losses;
        l.critic += critic as f64;
        l.actor += actor as f64;
        l.q += q as f64;
        l.n += 1;
    }

    /// Takes the loss sums since the last call.
    pub fn take_losses(&self) -> LossSums {
        let mut r = lock(&self.rates);
        let l = std::mem::take(&mut r.losses);
        if l.n > 0 {
            let n = l.n as f64;
            r.last_losses = Some([l.critic / n, l.actor / n, l.q / n]);
        }
        l
    }

    /// Counts a reported training episode.
    pub fn add_episode(&self, e: &pb::EpisodeMetrics) {
        self.episodes.fetch_add(1, Ordering::Relaxed);
        lock(&self.rates).episodes.add(e);
    }

    /// Takes the episode sums since the last call.
    pub fn take_episodes(&self) -> EpisodeSums {
        std::mem::take(&mut lock(&self.rates).episodes)
    }

    /// Mean critic loss, actor loss and Q over the steps of the last [`Self::take_losses`] window.
    pub fn last_losses(&self) -> Option<[f64; 3]> {
        lock(&self.rates).last_losses
    }

    /// Adds reported decisions, and the enveloped ones among them (saturating: a counter never wraps).
    pub fn add_decisions(&self, n: u64, enveloped: u64) {
        let add = |c: &AtomicU64, n: u64| {
            let _ = c.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |d| Some(d.saturating_add(n)));
        };
        add(&self.decisions, n);
        add(&self.enveloped, enveloped.min(n));
    }

    /// Learner steps per second, over the time since the previous call (at least a second).
    pub fn steps_per_second(&self) -> f64 {
        let mut r = lock(&self.rates);
        let now = Instant::now();
        let steps = self.steps.load(Ordering::Relaxed);
        let dt = now.duration_since(r.mark.0).as_secs_f64();
        if dt >= 1.0 {
            r.steps_per_second = steps.saturating_sub(r.mark.1) as f64 / dt;
            r.mark = (now, steps);
        }
        r.steps_per_second
    }
}

/// Reporting sources remembered for the version-lag metric (bounds memory against bad clients).
const MAX_SOURCES: usize = 1024;

#[derive(Debug)]
struct Record {
    summary: Summary,
    latest: Option<pb::EvaluationReport>,
    sources: BTreeMap<String, u64>,
    criteria: Criteria,
}

/// The run's record: its summary, the latest evaluation round, what convergence means, and the
/// policy version each reporting actor or evaluator drives with.
#[derive(Debug)]
pub struct RunRecord {
    state: Mutex<Record>,
    evals: mpsc::UnboundedSender<pb::EvaluationReport>,
}

impl RunRecord {
    /// A record starting from `summary`; judged evaluation rounds are forwarded to `evals` (the stop
    /// decision and the run-folder writer).
    pub fn new(summary: Summary, evals: mpsc::UnboundedSender<pb::EvaluationReport>) -> Self {
        let state = Record { summary, latest: None, sources: BTreeMap::new(), criteria: Criteria::default() };
        Self { state: Mutex::new(state), evals }
    }

    /// Notes the policy version a reporting actor or evaluator drives with.
    pub fn record_source(&self, source: &str, policy_version: u64) {
        let mut s = lock(&self.state);
        if let Some(v) = s.sources.get_mut(source) {
            *v = policy_version;
        } else if s.sources.len() < MAX_SOURCES {
            s.sources.insert(source.to_owned(), policy_version);
        }
    }

    /// The policy version of each reporting source, by name.
    pub fn source_versions(&self) -> Vec<(String, u64)> {
        lock(&self.state).sources.iter().map(|(k, v)| (k.clone(), *v)).collect()
    }

    /// Sets what convergence means to this learner.
    pub fn set_criteria(&self, c: Criteria) {
        lock(&self.state).criteria = c;
    }

    /// Judges an evaluation round by the learner's criteria (see [`reports::judge`]) and records it at
    /// `wall_time_s` on the learner's clock; returns the updated summary.
    pub fn record_evaluation(&self, ev: pb::EvaluationReport, wall_time_s: f64) -> Summary {
        let mut s = lock(&self.state);
        let (converged, discriminated) = (s.summary.converged, s.summary.time_to_discrimination_s.is_some());
        let mut ev = reports::judge(ev, &s.criteria, converged, discriminated);
        ev.wall_time_s = wall_time_s;
        s.summary.record(&ev);
        // The milestone policy travels to the run folder once; the latest round is kept without it.
        s.latest = Some(pb::EvaluationReport { milestone_policy: Vec::new(), ..ev.clone() });
        let summary = s.summary.clone();
        drop(s);
        let _ = self.evals.send(ev);
        summary
    }

    /// The summary so far.
    pub fn summary(&self) -> Summary {
        lock(&self.state).summary.clone()
    }

    /// The latest evaluation round.
    pub fn latest_evaluation(&self) -> Option<pb::EvaluationReport> {
        lock(&self.state).latest.clone()
    }
}

/// What the learner's parts share.
#[derive(Debug)]
pub struct LearnerShared {
    /// Versioned parameters out.
    pub params: ParameterHub,
    /// Steps, decisions, waits, losses.
    pub counters: Counters,
    /// Summary, evaluations, criteria, sources.
    pub record: RunRecord,
    /// Every actor life's account of its transitions.
    pub accounts: crate::accounting::Accounts,
    stop: watch::Sender<bool>,
    replay: ShardedClient,
}

impl LearnerShared {
    /// Shared state starting from `initial` (already versioned) over `replay`; evaluation reports are
    /// forwarded to `evals`. The clock and decisions continue from `summary` (zero for a new run).
    pub fn new(
        initial: PolicySet,
        summary: Summary,
        replay: ShardedClient,
        evals: mpsc::UnboundedSender<pb::EvaluationReport>,
    ) -> Result<Arc<Self>, genepi_policy::Error> {
        let counters = Counters::resumed(initial.learner_step, summary.wall_time_s, summary.decisions);
        Ok(Arc::new(Self {
            params: ParameterHub::new(initial)?,
            counters,
            record: RunRecord::new(summary, evals),
            accounts: Default::default(),
            stop: watch::channel(false).0,
            replay,
        }))
    }

    /// Judges and records an evaluation round on the learner's clock ([`RunRecord::record_evaluation`]).
    pub fn record_evaluation(&self, ev: pb::EvaluationReport) -> Summary {
        self.record.record_evaluation(ev, self.counters.elapsed_s())
    }

    /// The replay shards the learner samples from.
    pub fn replay(&self) -> &ShardedClient {
        &self.replay
    }

    /// Asks every part to stop.
    pub fn request_stop(&self) {
        self.stop.send_replace(true);
    }

    /// Whether a stop was asked for.
    pub fn stopping(&self) -> bool {
        *self.stop.borrow()
    }

    /// A receiver that changes when a stop is asked for.
    pub fn stop_signal(&self) -> watch::Receiver<bool> {
        self.stop.subscribe()
    }
}
