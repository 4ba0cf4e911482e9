//! The `Learner` gRPC service: versioned parameters out (latest only), status, episode and
//! evaluation reports in, over the learner's [`LearnerShared`] state.

use crate::reports;
pub use crate::shared::{LearnerShared, snapshot};
use genepi_proto::access::{Caller, Role};
use genepi_proto::pb;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status, Streaming};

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
        let mut rx = self.shared.params.snapshots();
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
        let summary = s.record.summary();
        let shards = s
            .replay()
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
            learner_step: s.counters.steps.load(Ordering::Relaxed),
            policy_version: s.params.version(),
            steps_per_second: s.counters.steps_per_second(),
            shards,
            latest_evaluation: s.record.latest_evaluation(),
            converged: summary.converged,
            discriminated: summary.time_to_discrimination_s.is_some(),
            elapsed_s: s.counters.elapsed_s(),
            decisions: s.counters.decisions.load(Ordering::Relaxed),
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
                self.shared.record.record_source(&r.source, r.policy_version);
            }
            self.shared.counters.add_decisions(r.decisions, r.enveloped);
            if let Some(a) = &r.account {
                self.shared.accounts.record(crate::accounting::Account::from_proto(a));
            }
            if let Some(e) = &r.episode {
                self.shared.counters.add_episode(e);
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
