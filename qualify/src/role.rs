//! The evaluator process: it blocks on a first parameter fetch, follows the learner's parameter
//! stream, and runs a noise-free round every `every_s` seconds with the newest parameters (the
//! discrimination checks and the driving test once converged), reporting each round to the learner.
//! It writes nothing to replay.

use crate::error::Result;
use crate::evaluator::Evaluator;
use crate::threads::OneCore;
use crate::wire::evaluation_to_proto;
use genepi_actor::parameters::subscribe;
use genepi_actor::reporter::send_reports;
use genepi_proto::access::Peer;
use genepi_proto::{Milestone, pb};
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// What an evaluator did.
#[derive(Debug, Default)]
pub struct EvaluatorStats {
    /// Rounds finished.
    pub rounds: AtomicU64,
    /// Policy version of the last round.
    pub policy_version: AtomicU64,
    /// Mean score of the last round (f32 bits).
    pub mean_score: AtomicU32,
    /// Worst agent score of the last round (f32 bits).
    pub worst_score: AtomicU32,
    /// Collisions of the last round.
    pub collisions: AtomicU64,
    /// Rounds that passed the convergence bar.
    pub passed_rounds: AtomicU64,
    /// Rounds whose report did not reach the learner.
    pub reports_failed: AtomicU64,
}

/// Settings of the evaluator process.
#[derive(Debug, Clone)]
pub struct EvaluatorRoleConfig {
    /// Its name in logs and reports.
    pub id: String,
    /// The evaluator (seeds, period, checks).
    pub evaluator: Evaluator,
    /// Its counters, live (for metrics).
    pub stats: Arc<EvaluatorStats>,
}

/// Runs the evaluator until `shutdown`: a noise-free round every `every_s` seconds with the latest
/// parameters, the discrimination checks once converged, each reported to the learner.
pub async fn run_evaluator(
    cfg: EvaluatorRoleConfig,
    learner: Peer,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<()> {
    tokio::pin!(shutdown);
    let Some((_, params)) = subscribe(&learner, &cfg.id, shutdown.as_mut()).await? else { return Ok(()) };
    let slot = &params.slot;
    let every = Duration::from_secs_f64(cfg.evaluator.config().every_s);
    let evaluator = Arc::new(cfg.evaluator.clone());
    // Rounds and checks on one thread for the whole life (see `OneCore`).
    let core = OneCore::new(&cfg.id)?;
    let mut converged = false;
    let mut reached: Vec<Milestone> = Vec::new();
    let start = Instant::now();
    let result = loop {
        let policy = slot.latest();
        let ev = evaluator.clone();
        let run = core.run("evaluator round", move || {
            let round = ev.round(&policy)?;
            Ok((round, policy))
        });
        let (round, policy) = tokio::select! {
            r = run => match r {
                Ok(x) => x,
                Err(e) => break Err(e),
            },
            _ = &mut shutdown => break Ok(()),
        };
        converged |= round.passed;
        let st = &cfg.stats;
        st.rounds.fetch_add(1, Ordering::Relaxed);
        st.passed_rounds.fetch_add(u64::from(round.passed), Ordering::Relaxed);
        st.policy_version.store(policy.version, Ordering::Relaxed);
        st.mean_score.store(round.mean_score.to_bits(), Ordering::Relaxed);
        st.worst_score.store(round.worst_score.to_bits(), Ordering::Relaxed);
        st.collisions.store(u64::from(round.collisions), Ordering::Relaxed);
        // Once converged: the discrimination checks and the driving test's probes at every round, and
        // the closed-loop cases once the policy also discriminates (qualification, docs/ROAD.md).
        let checks = if converged {
            let (ev, p) = (evaluator.clone(), policy.clone());
            let checks = core.run("evaluator checks", move || {
                let c = ev.config();
                let disc = if c.discrimination { Some(ev.discrimination(&p)?) } else { None };
                let drive = if c.qualification {
                    let closed_loop = disc.as_ref().is_some_and(|d| d.passed);
                    Some(ev.driving_test(&p, closed_loop)?)
                } else {
                    None
                };
                Ok((disc, drive))
            });
            tokio::select! {
                r = checks => match r {
                    Ok(x) => x,
                    Err(e) => break Err(e),
                },
                _ = &mut shutdown => break Ok(()),
            }
        } else {
            (None, None)
        };
        let (disc, drive) = checks;
        let mut evaluation = evaluation_to_proto(
            &round,
            disc.as_ref(),
            drive.as_ref(),
            policy.version,
            policy.learner_step,
            start.elapsed().as_secs_f64(),
        );
        // The first round to reach each milestone carries the policy it evaluated.
        for (m, now) in [
            (Milestone::Converged, round.passed),
            (Milestone::Discriminated, evaluation.discriminated == Some(true)),
            (Milestone::Qualified, evaluation.qualified == Some(true)),
        ] {
            if now && !reached.contains(&m) {
                reached.push(m);
                evaluation.milestones.push(m.to_string());
            }
        }
        if !evaluation.milestones.is_empty() {
            match policy.to_bytes() {
                Ok(b) => evaluation.milestone_policy = b,
                Err(e) => tracing::warn!(evaluator = %cfg.id, error = %e, "could not serialise a milestone policy"),
            }
        }
        let report = pb::EpisodeReport {
            source: cfg.id.clone(),
            policy_version: policy.version,
            evaluation: Some(evaluation),
            ..Default::default()
        };
        if let Err(e) = send_reports(&learner, vec![report]).await {
            cfg.stats.reports_failed.fetch_add(1, Ordering::Relaxed);
            tracing::warn!(evaluator = %cfg.id, error = %e.message(), "could not report an evaluation round");
        }
        tokio::select! {
            _ = tokio::time::sleep(every) => {}
            _ = &mut shutdown => break Ok(()),
        }
    };
    params.stop();
    params.abort();
    result
}
