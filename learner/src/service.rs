//! The `Learner` gRPC service: versioned parameters out (latest only), status, episode and
//! evaluation reports in. [`LearnerShared`] is the state the service, the learner thread and the run
//! folder writer share.

use crate::reports::{self, Criteria};
use crate::run::Summary;
use genepi_policy::PolicySet;
use genepi_proto::access::{Caller, Role};
use genepi_proto::pb;
use genepi_replay::ShardedClient;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;
use tokio::sync::{mpsc, watch};
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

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

#[derive(Debug)]
struct State {
    summary: Summary,
    latest: Option<pb::EvaluationReport>,
    losses: LossSums,
    last_losses: Option<[f64; 3]>,
    sources: std::collections::BTreeMap<String, u64>,
    rate_mark: (Instant, u64),
    steps_per_second: f64,
    criteria: Criteria,
}

/// Reporting sources remembered for the version-lag metric (bounds memory against bad clients).
const MAX_SOURCES: usize = 1024;

/// What the learner's parts share.
#[derive(Debug)]
pub struct LearnerShared {
    snapshot: watch::Sender<Option<Arc<pb::PolicySnapshot>>>,
    policy: watch::Sender<Arc<PolicySet>>,
    /// Learner steps.
    pub steps: AtomicU64,
    /// Latest published policy version.
    pub version: AtomicU64,
    /// Agent decisions reported by actors.
    pub decisions: AtomicU64,
    /// Training episodes reported by actors.
    pub episodes: AtomicU64,
    /// Microseconds the learner thread waited for a sampled batch (an empty replay, or the rate
    /// limiter holding the learner back to the actors' pace).
    pub sample_wait_us: AtomicU64,
    start: Instant,
    state: Mutex<State>,
    evals: mpsc::UnboundedSender<pb::EvaluationReport>,
    stop: watch::Sender<bool>,
    replay: ShardedClient,
}

impl LearnerShared {
    /// Shared state starting from `initial` (already versioned); evaluation reports are forwarded to
    /// `evals`.
    pub fn new(
        initial: PolicySet,
        summary: Summary,
        replay: ShardedClient,
        evals: mpsc::UnboundedSender<pb::EvaluationReport>,
    ) -> Result<Arc<Self>, genepi_policy::Error> {
        let snap = snapshot(&initial)?;
        let version = initial.version;
        let steps = initial.learner_step;
        let now = Instant::now();
        Ok(Arc::new(Self {
            snapshot: watch::channel(Some(Arc::new(snap))).0,
            policy: watch::channel(Arc::new(initial)).0,
            steps: AtomicU64::new(steps),
            version: AtomicU64::new(version),
            decisions: AtomicU64::new(0),
            episodes: AtomicU64::new(0),
            sample_wait_us: AtomicU64::new(0),
            start: now,
            state: Mutex::new(State {
                summary,
                latest: None,
                losses: LossSums::default(),
                last_losses: None,
                sources: Default::default(),
                rate_mark: (now, steps),
                steps_per_second: 0.0,
                criteria: Criteria::default(),
            }),
            evals,
            stop: watch::channel(false).0,
            replay,
        }))
    }

    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Seconds since the learner started.
    pub fn elapsed_s(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Publishes a new policy set (its version already set) to parameter subscribers and the policy
    /// service.
    pub fn publish(&self, set: PolicySet) -> Result<(), genepi_policy::Error> {
        let snap = snapshot(&set)?;
        self.version.store(set.version, Ordering::Release);
        self.snapshot.send_replace(Some(Arc::new(snap)));
        self.policy.send_replace(Arc::new(set));
        Ok(())
    }

    /// The latest policy set, as the policy service sees it.
    pub fn policy(&self) -> watch::Receiver<Arc<PolicySet>> {
        self.policy.subscribe()
    }

    /// Adds one step's losses.
    pub fn add_losses(&self, critic: f32, actor: f32, q: f32) {
        let mut s = self.state();
        s.losses.critic += critic as f64;
        s.losses.actor += actor as f64;
        s.losses.q += q as f64;
        s.losses.n += 1;
    }

    /// Takes the loss sums since the last call.
    pub fn take_losses(&self) -> LossSums {
        let mut s = self.state();
        let l = std::mem::take(&mut s.losses);
        if l.n > 0 {
            let n = l.n as f64;
            s.last_losses = Some([l.critic / n, l.actor / n, l.q / n]);
        }
        l
    }

    /// Notes the policy version a reporting actor or evaluator drives with.
    pub fn record_source(&self, source: &str, policy_version: u64) {
        let mut s = self.state();
        if let Some(v) = s.sources.get_mut(source) {
            *v = policy_version;
        } else if s.sources.len() < MAX_SOURCES {
            s.sources.insert(source.to_owned(), policy_version);
        }
    }

    /// The policy version of each reporting source, by name.
    pub fn source_versions(&self) -> Vec<(String, u64)> {
        self.state().sources.iter().map(|(k, v)| (k.clone(), *v)).collect()
    }

    /// Mean critic loss, actor loss and Q over the steps of the last [`Self::take_losses`] window.
    pub fn last_losses(&self) -> Option<[f64; 3]> {
        self.state().last_losses
    }

    /// Sets what convergence means to this learner.
    pub fn set_criteria(&self, c: Criteria) {
        self.state().criteria = c;
    }

    /// Adds reported decisions (saturating: a counter never wraps).
    pub fn add_decisions(&self, n: u64) {
        let _ = self.decisions.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |d| Some(d.saturating_add(n)));
    }

    /// Judges an evaluation round by the learner's criteria (see [`reports::judge`]) and records it on
    /// the learner's clock; returns the updated summary.
    pub fn record_evaluation(&self, ev: pb::EvaluationReport) -> Summary {
        let mut s = self.state();
        let (converged, discriminated) = (s.summary.converged, s.summary.time_to_discrimination_s.is_some());
        let mut ev = reports::judge(ev, &s.criteria, converged, discriminated);
        ev.wall_time_s = self.elapsed_s();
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
        self.state().summary.clone()
    }

    /// The latest evaluation round.
    pub fn latest_evaluation(&self) -> Option<pb::EvaluationReport> {
        self.state().latest.clone()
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

    /// Learner steps per second, over the time since the previous call (at least a second).
    pub fn steps_per_second(&self) -> f64 {
        let mut s = self.state();
        let now = Instant::now();
        let steps = self.steps.load(Ordering::Relaxed);
        let dt = now.duration_since(s.rate_mark.0).as_secs_f64();
        if dt >= 1.0 {
            s.steps_per_second = (steps - s.rate_mark.1) as f64 / dt;
            s.rate_mark = (now, steps);
        }
        s.steps_per_second
    }
}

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

/// The service.
#[derive(Debug, Clone)]
pub struct LearnerService {
    shared: Arc<LearnerShared>,
}

impl LearnerService {
    /// A service over `shared`.
    pub fn new(shared: Arc<LearnerShared>) -> Self {
        Self { shared }
    }
}

#[tonic::async_trait]
impl pb::learner_server::Learner for LearnerService {
    type ParametersStream = ReceiverStream<Result<pb::PolicySnapshot, Status>>;

    async fn parameters(
        &self,
        request: Request<pb::ParametersRequest>,
    ) -> Result<Response<Self::ParametersStream>, Status> {
        let req = request.into_inner();
        let mut rx = self.shared.snapshot.subscribe();
        let mut stop = self.shared.stop_signal();
        // One slot: while a slow subscriber reads, newer versions replace older ones in the watch.
        let (tx, out) = mpsc::channel(1);
        tracing::debug!(subscriber = %req.subscriber, min_version = req.min_version, "parameter subscription");
        tokio::spawn(async move {
            let mut last = None;
            loop {
                let snap = rx.borrow_and_update().clone();
                if let Some(s) = snap
                    && s.version >= req.min_version
                    && last != Some(s.version)
                {
                    last = Some(s.version);
                    if tx.send(Ok((*s).clone())).await.is_err() {
                        return;
                    }
                }
                if *stop.borrow() {
                    return;
                }
                tokio::select! {
                    r = rx.changed() => if r.is_err() { return },
                    _ = stop.changed() => return,
                    _ = tx.closed() => return,
                }
            }
        });
        Ok(Response::new(ReceiverStream::new(out)))
    }

    async fn status(&self, _request: Request<pb::StatusRequest>) -> Result<Response<pb::StatusResponse>, Status> {
        let s = &self.shared;
        let summary = s.summary();
        let shards = s
            .replay
            .info()
            .await
            .into_iter()
            .map(|(address, r)| match r {
                Ok(info) => pb::ShardStatus {
                    address,
                    reachable: true,
                    size: info.tables.iter().map(|t| t.size).sum(),
                    inserted: info.tables.iter().map(|t| t.inserted).sum(),
                    sampled: info.tables.iter().map(|t| t.sampled).sum(),
                },
                Err(_) => pb::ShardStatus { address, reachable: false, ..Default::default() },
            })
            .collect();
        Ok(Response::new(pb::StatusResponse {
            learner_step: s.steps.load(Ordering::Relaxed),
            policy_version: s.version.load(Ordering::Relaxed),
            steps_per_second: s.steps_per_second(),
            shards,
            latest_evaluation: s.latest_evaluation(),
            converged: summary.converged,
            discriminated: summary.time_to_discrimination_s.is_some(),
            elapsed_s: s.elapsed_s(),
            decisions: s.decisions.load(Ordering::Relaxed),
        }))
    }

    async fn report_episodes(
        &self,
        request: Request<Streaming<pb::EpisodeReport>>,
    ) -> Result<Response<pb::ReportSummary>, Status> {
        let caller = Caller::of(&request);
        let mut stream = request.into_inner();
        let mut received = 0;
        let taken = |received: u64, s: Status| {
            Status::new(
                s.code(),
                format!("report {received}: {}; the {received} reports before it are taken", s.message()),
            )
        };
        while let Some(r) = stream.message().await.map_err(|s| taken(received, genepi_proto::grpc::read_error(s)))? {
            reports::validate(&r).map_err(|s| taken(received, s))?;
            if r.evaluation.is_some() && !caller.may_act_as(Role::Evaluator) {
                return Err(taken(
                    received,
                    Status::permission_denied("evaluation rounds are taken only from the evaluator role's token"),
                ));
            }
            received += 1;
            if !r.source.is_empty() {
                self.shared.record_source(&r.source, r.policy_version);
            }
            self.shared.add_decisions(r.decisions);
            if r.episode.is_some() {
                self.shared.episodes.fetch_add(1, Ordering::Relaxed);
            }
            if let Some(ev) = r.evaluation {
                tracing::info!(
                    source = %r.source,
                    step = ev.learner_step,
                    mean = ev.mean_score,
                    worst = ev.worst_score,
                    collisions = ev.collisions,
                    claimed_passed = ev.passed,
                    discriminated = ?ev.discriminated,
                    "evaluation round"
                );
                self.shared.record_evaluation(ev);
            }
        }
        Ok(Response::new(pb::ReportSummary { received }))
    }
}
