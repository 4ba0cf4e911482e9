//! The sources of each role; every name here is listed in `docs/METRICS.md`.

use super::{Family, Registry};
use genepi_actor::role::unix_ms;
use genepi_actor::stats::ActorStats;
use genepi_learner::service::LearnerShared;
use genepi_qualify::role::EvaluatorStats;
use genepi_replay::TableSet;
use std::sync::Arc;
use std::sync::atomic::Ordering::Relaxed;

/// A replay shard's tables.
pub fn replay(registry: &Registry, shard: &str, tables: Arc<TableSet>) {
    let shard = shard.to_owned();
    registry.register(move || {
        let mut f = [
            Family::gauge("genepi_replay_size", "Items held, per table."),
            Family::gauge("genepi_replay_capacity", "Items a table holds at most."),
            Family::counter("genepi_replay_inserted_total", "Items inserted, per table.")
                .with_rate("genepi_replay_inserts_per_second", "Items inserted per second (last ~10 s)."),
            Family::counter("genepi_replay_sampled_total", "Items sampled, per table.")
                .with_rate("genepi_replay_samples_per_second", "Items sampled per second (last ~10 s)."),
            Family::counter("genepi_replay_removed_total", "Items removed by capacity or max_times_sampled."),
            Family::counter("genepi_replay_rejected_batches_total", "Inserted batches refused as bad input."),
            Family::counter("genepi_replay_limiter_insert_waits_total", "Insert calls the rate limiter held."),
            Family::counter("genepi_replay_limiter_sample_waits_total", "Sample calls the rate limiter held."),
            Family::counter(
                "genepi_replay_duplicates_total",
                "Rows a writer sent again that the table already held (skipped, not stored twice).",
            ),
            Family::gauge(
                "genepi_replay_crash_restores",
                "Restores from a checkpoint that was not the table's final one (the shard was killed).",
            ),
        ];
        for t in tables.iter() {
            let i = t.info();
            let l = || vec![("shard", shard.clone()), ("table", t.name().to_owned())];
            let values = [
                i.size as f64,
                i.config.capacity as f64,
                i.inserted as f64,
                i.sampled as f64,
                i.removed as f64,
                i.rejected_batches as f64,
                i.limiter.insert_waits as f64,
                i.limiter.sample_waits as f64,
                i.duplicates as f64,
                f64::from(i.crash_restores),
            ];
            for (fam, v) in f.iter_mut().zip(values) {
                fam.labelled(l(), v);
            }
        }
        f.into()
    });
}

/// The learner: steps, losses, versions, reports and the latest evaluation.
pub fn learner(registry: &Registry, shared: Arc<LearnerShared>) {
    registry.register(move || {
        let s = &shared;
        let version = s.params.version();
        let summary = s.record.summary();
        let mut out = vec![
            Family::counter("genepi_learner_steps_total", "Learner steps (gradient updates).")
                .with_rate("genepi_learner_steps_per_second", "Learner steps per second (last ~10 s).")
                .value(s.counters.steps.load(Relaxed) as f64),
            Family::gauge("genepi_learner_policy_version", "Latest published policy version.").value(version as f64),
            Family::counter("genepi_learner_decisions_total", "Agent decisions reported by actors.")
                .with_rate("genepi_learner_decisions_per_second", "Reported agent decisions per second (last ~10 s).")
                .value(s.counters.decisions.load(Relaxed) as f64),
            Family::counter("genepi_learner_episodes_total", "Training episodes reported by actors.")
                .value(s.counters.episodes.load(Relaxed) as f64),
            Family::counter(
                "genepi_learner_sample_wait_seconds_total",
                "Seconds the learner thread waited for sampled batches (replay filling or rate limiter).",
            )
            .value(s.counters.sample_wait_us.load(Relaxed) as f64 / 1e6),
            Family::gauge("genepi_learner_uptime_seconds", "Seconds since the learner started.")
                .value(s.counters.elapsed_s()),
            Family::counter("genepi_learner_evaluation_rounds_total", "Evaluation rounds received.")
                .value(summary.rounds as f64),
            Family::gauge("genepi_learner_converged", "1 once an evaluation round passed the bar (docs/ROAD.md).")
                .value(f64::from(u8::from(summary.converged))),
            Family::gauge("genepi_learner_discriminated", "1 once the policy discriminated motivations.")
                .value(f64::from(u8::from(summary.time_to_discrimination_s.is_some()))),
        ];
        if let Some([critic, actor, q]) = s.counters.last_losses() {
            out.push(
                Family::gauge("genepi_learner_critic_loss", "Mean critic loss, last metrics window.").value(critic),
            );
            out.push(Family::gauge("genepi_learner_actor_loss", "Mean actor loss, last metrics window.").value(actor));
            out.push(Family::gauge("genepi_learner_q_mean", "Mean Q of the policy's actions, last window.").value(q));
        }
        if let Some(ev) = s.record.latest_evaluation() {
            out.push(
                Family::gauge("genepi_eval_mean_score", "Mean agent score, latest round.").value(ev.mean_score.into()),
            );
            out.push(
                Family::gauge("genepi_eval_worst_score", "Worst agent score, latest round.")
                    .value(ev.worst_score.into()),
            );
            out.push(Family::gauge("genepi_eval_collisions", "Collisions, latest round.").value(ev.collisions.into()));
            out.push(
                Family::gauge("genepi_eval_policy_version", "Policy version of the latest round.")
                    .value(ev.policy_version as f64),
            );
        }
        let mut lag = Family::gauge(
            "genepi_learner_source_version_lag",
            "Published version minus the version a reporting actor or evaluator drives with.",
        );
        for (source, v) in s.record.source_versions() {
            lag.labelled(vec![("source", source)], version.saturating_sub(v) as f64);
        }
        out.push(lag);
        out
    });
}

/// An actor.
pub fn actor(registry: &Registry, id: &str, stats: Arc<ActorStats>) {
    let id = id.to_owned();
    registry.register(move || {
        let s = &stats;
        let parameters_at = s.parameters_unix_ms.load(Relaxed);
        let mut out = vec![
            Family::counter("genepi_actor_decisions_total", "Agent decisions made.")
                .with_rate("genepi_actor_decisions_per_second", "Agent decisions per second (last ~10 s).")
                .value(s.decisions.load(Relaxed) as f64),
            Family::counter("genepi_actor_episodes_total", "Training episodes finished.")
                .value(s.episodes.load(Relaxed) as f64),
            Family::counter("genepi_actor_transitions_sent_total", "Transitions stored in replay.")
                .value(s.transitions_sent.load(Relaxed) as f64),
            Family::counter("genepi_actor_transitions_dropped_total", "Transitions dropped (replay away, or refused).")
                .value(s.transitions_dropped.load(Relaxed) as f64),
            Family::counter("genepi_actor_transitions_generated_total", "Transitions made (put into the outbox).")
                .value(s.account.generated.load(Relaxed) as f64),
            {
                let a = &s.account;
                let mut f = Family::counter(
                    "genepi_actor_transitions_dropped_by_reason_total",
                    "Transitions dropped or cut, by reason (outbox: the bound while no shard takes batches; \
                     refused; shutdown: queued when stopped; cut: in a call cut when stopped).",
                );
                for (reason, c) in [
                    ("outbox", &a.dropped_outbox),
                    ("refused", &a.dropped_refused),
                    ("shutdown", &a.dropped_shutdown),
                    ("cut", &a.cut_at_shutdown),
                ] {
                    f.labelled(vec![("reason", reason.to_owned())], c.load(Relaxed) as f64);
                }
                f
            },
            Family::counter("genepi_actor_reports_dropped_total", "Episode reports dropped (learner away).")
                .value(s.reports_dropped.load(Relaxed) as f64),
            Family::gauge("genepi_actor_pending_batches", "Transition batches waiting for replay.")
                .value(s.pending_batches.load(Relaxed) as f64),
            Family::gauge("genepi_actor_policy_version", "Policy version it drives with.")
                .value(s.policy_version.load(Relaxed) as f64),
        ];
        if parameters_at > 0 {
            let age = unix_ms().saturating_sub(parameters_at) as f64 / 1e3;
            out.push(
                Family::gauge("genepi_actor_parameters_age_seconds", "Seconds since it last got newer parameters.")
                    .value(age),
            );
        }
        for f in &mut out {
            for (labels, _) in &mut f.samples {
                labels.push(("actor", id.clone()));
            }
        }
        out
    });
}

/// The policy service.
pub fn policy(registry: &Registry, stats: Arc<genepi_policy::service::PolicyStats>) {
    registry.register(move || {
        vec![
            Family::counter("genepi_policy_act_requests_total", "Act calls.")
                .with_rate("genepi_policy_act_requests_per_second", "Act calls per second (last ~10 s).")
                .value(stats.requests.load(Relaxed) as f64),
            Family::counter("genepi_policy_drivers_total", "Drivers answered by Act.")
                .with_rate("genepi_policy_actions_per_second", "Drivers answered per second (last ~10 s).")
                .value(stats.drivers.load(Relaxed) as f64),
            Family::counter("genepi_policy_act_refused_total", "Act calls refused as bad input.")
                .value(stats.refused.load(Relaxed) as f64),
        ]
    });
}

/// The evaluator.
pub fn evaluator(registry: &Registry, stats: Arc<EvaluatorStats>) {
    registry.register(move || {
        let s = &stats;
        let score = |a: &std::sync::atomic::AtomicU32| f64::from(f32::from_bits(a.load(Relaxed)));
        let mut out = vec![
            Family::counter("genepi_evaluator_rounds_total", "Evaluation rounds finished.")
                .value(s.rounds.load(Relaxed) as f64),
            Family::counter("genepi_evaluator_passed_rounds_total", "Rounds that passed the convergence bar.")
                .value(s.passed_rounds.load(Relaxed) as f64),
            Family::counter("genepi_evaluator_reports_failed_total", "Rounds whose report did not reach the learner.")
                .value(s.reports_failed.load(Relaxed) as f64),
        ];
        if s.rounds.load(Relaxed) > 0 {
            out.push(
                Family::gauge("genepi_evaluator_mean_score", "Mean agent score, last round.")
                    .value(score(&s.mean_score)),
            );
            out.push(
                Family::gauge("genepi_evaluator_worst_score", "Worst agent score, last round.")
                    .value(score(&s.worst_score)),
            );
            out.push(
                Family::gauge("genepi_evaluator_collisions", "Collisions, last round.")
                    .value(s.collisions.load(Relaxed) as f64),
            );
            out.push(
                Family::gauge("genepi_evaluator_policy_version", "Policy version of the last round.")
                    .value(s.policy_version.load(Relaxed) as f64),
            );
        }
        out
    });
}
