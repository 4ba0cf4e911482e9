//! Actor and evaluator processes: they block on a first parameter fetch, then follow the learner's
//! parameter stream; the actor sends its transitions to the replay shards in batches and reports its
//! finished episodes; the evaluator reports its rounds. When the learner or a shard goes away they
//! keep driving with the parameters they have, reconnect with backoff, and bound what they hold
//! meanwhile, counting what they drop.

use crate::actor::{Actor, ActorConfig};
use crate::error::{Error, Result};
use crate::evaluator::Evaluator;
use crate::outbox::{Outbox, SenderStats, send_loop};
use crate::wire::{episode_to_proto, evaluation_to_proto};
use genepi_policy::PolicySet;
use genepi_proto::access::{AuthChannel, Peer};
use genepi_proto::grpc::MAX_MESSAGE_BYTES;
use genepi_proto::pb;
use genepi_proto::pb::learner_client::LearnerClient;
use genepi_replay::ShardedClient;
use genepi_replay::client::Backoff;
use genepi_sim::SegmentConfig;
use std::collections::VecDeque;
use std::future::Future;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// The newest policy set received; readers never see a backlog, only the latest.
#[derive(Debug)]
pub struct ParameterSlot {
    latest: Mutex<Arc<PolicySet>>,
    version: AtomicU64,
}

impl ParameterSlot {
    /// A slot holding `initial`.
    pub fn new(initial: PolicySet) -> Self {
        Self { version: AtomicU64::new(initial.version), latest: Mutex::new(Arc::new(initial)) }
    }

    /// Replaces the content with a newer set.
    pub fn publish(&self, set: PolicySet) {
        let v = set.version;
        *self.latest.lock().unwrap_or_else(PoisonError::into_inner) = Arc::new(set);
        self.version.store(v, Ordering::Release);
    }

    /// The version of the latest set.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// The latest set.
    pub fn latest(&self) -> Arc<PolicySet> {
        self.latest.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }
}

fn learner_client(peer: &Peer) -> LearnerClient<AuthChannel> {
    LearnerClient::new(peer.auth_channel())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES)
}

/// A refusal of the client's credentials: retrying cannot help.
fn refused(s: &tonic::Status) -> bool {
    matches!(s.code(), tonic::Code::Unauthenticated | tonic::Code::PermissionDenied)
}

/// Waits for the first parameter snapshot from the learner, retrying with backoff; `None` if `stop`
/// turns true first.
pub async fn first_parameters(
    channel: Peer,
    subscriber: &str,
    stop: &mut tokio::sync::watch::Receiver<bool>,
) -> Result<Option<PolicySet>> {
    let mut backoff = Backoff::default();
    loop {
        let mut c = learner_client(&channel);
        let req = pb::ParametersRequest { subscriber: subscriber.into(), min_version: 0 };
        let got = async {
            let mut s = c.parameters(req).await?.into_inner();
            s.message().await
        };
        tokio::select! {
            r = got => match r {
                Ok(Some(snap)) => {
                    let set = PolicySet::from_bytes(&snap.weights, &candle_core_device())?;
                    return Ok(Some(set));
                }
                Ok(None) => tracing::debug!(%subscriber, "parameter stream ended before a snapshot"),
                Err(e) if refused(&e) => {
                    return Err(Error::Config {
                        field: "token".into(),
                        problem: format!("the learner refused this client's credentials: {}", e.message()),
                    });
                }
                Err(e) => tracing::debug!(%subscriber, error = %e.message(), "waiting for the learner"),
            },
            _ = stop.wait_for(|s| *s) => return Ok(None),
        }
        let wait = backoff.next_wait();
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = stop.wait_for(|s| *s) => return Ok(None),
        }
    }
}

fn candle_core_device() -> candle_core::Device {
    candle_core::Device::Cpu
}

/// Follows the parameter stream into `slot` until `stop`, reconnecting with backoff; a slow reader
/// gets the newest version, never a backlog.
pub async fn follow_parameters(
    channel: Peer,
    subscriber: String,
    slot: Arc<ParameterSlot>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let mut backoff = Backoff::default();
    while !*stop.borrow() {
        let mut c = learner_client(&channel);
        let req = pb::ParametersRequest { subscriber: subscriber.clone(), min_version: slot.version() + 1 };
        match c.parameters(req).await {
            Ok(resp) => {
                let mut s = resp.into_inner();
                loop {
                    let msg = tokio::select! {
                        m = s.message() => m,
                        _ = stop.wait_for(|s| *s) => return,
                    };
                    match msg {
                        Ok(Some(snap)) => {
                            backoff.reset();
                            if snap.version <= slot.version() {
                                continue;
                            }
                            match PolicySet::from_bytes(&snap.weights, &candle_core_device()) {
                                Ok(set) => slot.publish(set),
                                Err(e) => tracing::error!(%subscriber, error = %e, "unreadable parameter snapshot"),
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            tracing::warn!(%subscriber, error = %e.message(), "parameter stream lost; driving on with version {}", slot.version());
                            break;
                        }
                    }
                }
            }
            Err(e) if refused(&e) => {
                tracing::error!(%subscriber, error = %e.message(), "the learner refused the credentials")
            }
            Err(e) => tracing::debug!(%subscriber, error = %e.message(), "learner unreachable"),
        }
        let wait = backoff.next_wait();
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = stop.wait_for(|s| *s) => return,
        }
    }
}

/// Sends `reports` to the learner in one `ReportEpisodes` call.
async fn send_reports(channel: &Peer, reports: Vec<pb::EpisodeReport>) -> std::result::Result<(), tonic::Status> {
    let mut c = learner_client(channel);
    let mut req = tonic::Request::new(tokio_stream::iter(reports));
    req.set_timeout(Duration::from_secs(10));
    c.report_episodes(req).await.map(|_| ())
}

/// Settings of an actor process.
#[derive(Debug, Clone)]
pub struct ActorRoleConfig {
    /// Its name in logs and reports (`actor-0`).
    pub id: String,
    /// Acting settings.
    pub actor: ActorConfig,
    /// What its segments look like.
    pub segment: SegmentConfig,
    /// Global id of its first agent.
    pub first_agent: u32,
    /// Agents it drives.
    pub agents: usize,
    /// Seed of its roads and noise.
    pub seed: u64,
    /// Transitions per insert.
    pub insert_batch: usize,
    /// Batches it holds while replay is unreachable; beyond, the oldest are dropped (and counted).
    pub max_buffered_batches: usize,
    /// Episode reports it holds while the learner is unreachable.
    pub max_buffered_reports: usize,
    /// Its counters, live (for metrics); [`run_actor`] returns them too.
    pub stats: Arc<ActorStats>,
}

impl ActorRoleConfig {
    /// An actor for `agents` agents from `first_agent`, with buffer defaults.
    pub fn new(
        id: &str,
        actor: ActorConfig,
        segment: SegmentConfig,
        first_agent: u32,
        agents: usize,
        seed: u64,
    ) -> Self {
        Self {
            id: id.into(),
            actor,
            segment,
            first_agent,
            agents,
            seed,
            insert_batch: 64,
            max_buffered_batches: 16,
            max_buffered_reports: 256,
            stats: Arc::default(),
        }
    }
}

/// What an actor did.
#[derive(Debug, Default)]
pub struct ActorStats {
    /// Agent decisions.
    pub decisions: AtomicU64,
    /// Transitions stored in replay.
    pub transitions_sent: AtomicU64,
    /// Transitions dropped while replay was unreachable.
    pub transitions_dropped: AtomicU64,
    /// Episode reports delivered.
    pub reports_sent: AtomicU64,
    /// Episode reports dropped while the learner was unreachable.
    pub reports_dropped: AtomicU64,
    /// Policy version it drives with.
    pub policy_version: AtomicU64,
    /// Training episodes finished.
    pub episodes: AtomicU64,
    /// When it last switched to newer parameters (milliseconds since the Unix epoch).
    pub parameters_unix_ms: AtomicU64,
    /// Transition batches waiting for replay.
    pub pending_batches: AtomicU64,
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// What an evaluator did.
#[derive(Debug, Default)]
pub struct EvaluatorStats {
    /// Rounds finished.
    pub rounds: AtomicU64,
    /// Policy version of the last round.
    pub policy_version: AtomicU64,
    /// Mean score of the last round (f32 bits).
    pub mean_score: std::sync::atomic::AtomicU32,
    /// Worst agent score of the last round (f32 bits).
    pub worst_score: std::sync::atomic::AtomicU32,
    /// Collisions of the last round.
    pub collisions: AtomicU64,
    /// Rounds that passed the convergence bar.
    pub passed_rounds: AtomicU64,
    /// Rounds whose report did not reach the learner.
    pub reports_failed: AtomicU64,
}

/// Runs an actor until `shutdown`: returns its counters.
pub async fn run_actor(
    cfg: ActorRoleConfig,
    learner: Peer,
    replay: ShardedClient,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<Arc<ActorStats>> {
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    let stats = cfg.stats.clone();
    tokio::pin!(shutdown);
    let first = tokio::select! {
        r = first_parameters(learner.clone(), &cfg.id, &mut stop_rx) => r?,
        _ = &mut shutdown => None,
    };
    let Some(first) = first else { return Ok(stats) };
    tracing::info!(actor = %cfg.id, version = first.version, agents = cfg.agents, "first parameters received; driving");
    let sharing = first.sharing();
    let slot = Arc::new(ParameterSlot::new(first.clone()));
    let follower = tokio::spawn(follow_parameters(learner.clone(), cfg.id.clone(), slot.clone(), stop_rx.clone()));
    let outbox = Arc::new(Outbox::new());
    let reports: Arc<Mutex<VecDeque<pb::EpisodeReport>>> = Arc::new(Mutex::new(VecDeque::new()));
    let stopped = Arc::new(AtomicBool::new(false));

    // Sender: oldest batch first, each transition stored once (see `outbox`). The writer id is new
    // with every start, so that a restarted actor's sequence numbers are never mistaken for resends.
    let sender = {
        let (outbox, stats, replay, stop) = (outbox.clone(), stats.clone(), replay.clone(), stop_rx.clone());
        let writer = format!("{}#{:x}", cfg.id, unix_ms() ^ (u64::from(std::process::id()) << 40));
        tokio::spawn(async move {
            let counters = SenderStats {
                sent: &stats.transitions_sent,
                dropped: &stats.transitions_dropped,
                pending: &stats.pending_batches,
            };
            send_loop(&outbox, &replay, &writer, |k| sharing.table_name(k), counters, stop).await;
        })
    };

    // Reporter: episodes and decisions once a second.
    let reporter = {
        let (reports, stats, learner, mut stop, id, cap) = (
            reports.clone(),
            stats.clone(),
            learner.clone(),
            stop_rx.clone(),
            cfg.id.clone(),
            cfg.max_buffered_reports,
        );
        tokio::spawn(async move {
            let mut reported_decisions = 0u64;
            loop {
                let done = tokio::select! {
                    _ = tokio::time::sleep(Duration::from_secs(1)) => false,
                    _ = stop.wait_for(|s| *s) => true,
                };
                let decisions = stats.decisions.load(Ordering::Relaxed);
                let mut batch: Vec<pb::EpisodeReport> =
                    reports.lock().unwrap_or_else(PoisonError::into_inner).drain(..).collect();
                batch.push(pb::EpisodeReport {
                    source: id.clone(),
                    policy_version: stats.policy_version.load(Ordering::Relaxed),
                    decisions: decisions - reported_decisions,
                    ..Default::default()
                });
                let n = batch.len() as u64 - 1;
                match send_reports(&learner, batch.clone()).await {
                    Ok(()) => {
                        reported_decisions = decisions;
                        stats.reports_sent.fetch_add(n, Ordering::Relaxed);
                    }
                    Err(_) => {
                        // Keep the episodes (bounded), not the decision count line.
                        batch.pop();
                        let mut q = reports.lock().unwrap_or_else(PoisonError::into_inner);
                        for r in batch.into_iter().rev() {
                            q.push_front(r);
                        }
                        while q.len() > cap {
                            q.pop_front();
                            stats.reports_dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                if done {
                    return;
                }
            }
        })
    };

    // The acting thread.
    let thread = {
        let (cfg, outbox, reports, stats, slot, stopped) =
            (cfg.clone(), outbox.clone(), reports.clone(), stats.clone(), slot.clone(), stopped.clone());
        std::thread::Builder::new()
            .name(cfg.id.clone())
            .spawn(move || -> Result<()> {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .build()
                    .map_err(|e| Error::Config { field: "threads".into(), problem: e.to_string() })?;
                pool.install(|| acting_loop(cfg, first, slot, outbox, reports, stats, stopped))
            })
            .map_err(|e| Error::Config { field: "actor thread".into(), problem: e.to_string() })?
    };

    shutdown.await;
    stopped.store(true, Ordering::Release);
    outbox.space.notify_all();
    let _ = stop_tx.send(true);
    let result = tokio::task::spawn_blocking(move || thread.join()).await;
    let _ = tokio::time::timeout(Duration::from_secs(5), reporter).await;
    sender.abort();
    follower.abort();
    let dropped_now = outbox.lock().transitions();
    stats.transitions_dropped.fetch_add(dropped_now, Ordering::Relaxed);
    tracing::info!(
        actor = %cfg.id,
        decisions = stats.decisions.load(Ordering::Relaxed),
        sent = stats.transitions_sent.load(Ordering::Relaxed),
        dropped = stats.transitions_dropped.load(Ordering::Relaxed),
        reports_dropped = stats.reports_dropped.load(Ordering::Relaxed),
        "actor stopped"
    );
    match result {
        Ok(Ok(r)) => r.map(|_| stats),
        _ => Err(Error::Config { field: "actor thread".into(), problem: "panicked".into() }),
    }
}

fn acting_loop(
    cfg: ActorRoleConfig,
    first: PolicySet,
    slot: Arc<ParameterSlot>,
    outbox: Arc<Outbox>,
    reports: Arc<Mutex<VecDeque<pb::EpisodeReport>>>,
    stats: Arc<ActorStats>,
    stopped: Arc<AtomicBool>,
) -> Result<()> {
    let mut actor = Actor::new(cfg.actor.clone(), &cfg.segment, cfg.first_agent, cfg.agents, first, cfg.seed)?;
    stats.policy_version.store(actor.policy().version, Ordering::Relaxed);
    stats.parameters_unix_ms.store(unix_ms(), Ordering::Relaxed);
    while !stopped.load(Ordering::Acquire) {
        if slot.version() != actor.policy().version {
            actor.set_policy(slot.latest().as_ref().clone())?;
            stats.policy_version.store(actor.policy().version, Ordering::Relaxed);
            stats.parameters_unix_ms.store(unix_ms(), Ordering::Relaxed);
        }
        let made = actor.step()?;
        stats.decisions.fetch_add(made as u64, Ordering::Relaxed);
        for m in actor.take_episodes() {
            stats.episodes.fetch_add(1, Ordering::Relaxed);
            let mut q = reports.lock().unwrap_or_else(PoisonError::into_inner);
            q.push_back(pb::EpisodeReport {
                source: cfg.id.clone(),
                policy_version: actor.policy().version,
                episode: Some(episode_to_proto(&m)),
                ..Default::default()
            });
            while q.len() > cfg.max_buffered_reports {
                q.pop_front();
                stats.reports_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
        for k in 0..actor.policy().len() {
            if actor.pending(k).len() < cfg.insert_batch {
                continue;
            }
            let batch = actor.take_pending(k);
            let mut st = outbox.lock();
            // Back-pressure while replay takes batches (its rate limiter sets the pace) ...
            while st.unpinned() >= cfg.max_buffered_batches && st.replay_ok && !stopped.load(Ordering::Acquire) {
                st =
                    outbox.space.wait_timeout(st, Duration::from_millis(100)).unwrap_or_else(PoisonError::into_inner).0;
            }
            // ... and a bounded buffer, oldest dropped, while it is unreachable.
            while st.unpinned() >= cfg.max_buffered_batches {
                if let Some(n) = st.drop_oldest() {
                    stats.transitions_dropped.fetch_add(n as u64, Ordering::Relaxed);
                }
            }
            st.push(k, batch);
            stats.pending_batches.store(st.queue.len() as u64, Ordering::Relaxed);
            drop(st);
            outbox.ready.notify_one();
        }
    }
    Ok(())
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
    let (stop_tx, mut stop_rx) = tokio::sync::watch::channel(false);
    tokio::pin!(shutdown);
    let first = tokio::select! {
        r = first_parameters(learner.clone(), &cfg.id, &mut stop_rx) => r?,
        _ = &mut shutdown => None,
    };
    let Some(first) = first else { return Ok(()) };
    let slot = Arc::new(ParameterSlot::new(first));
    let follower = tokio::spawn(follow_parameters(learner.clone(), cfg.id.clone(), slot.clone(), stop_rx.clone()));
    let every = Duration::from_secs_f64(cfg.evaluator.config().every_s);
    let evaluator = Arc::new(cfg.evaluator.clone());
    let mut converged = false;
    let mut reached: Vec<&str> = Vec::new();
    let start = Instant::now();
    let result = loop {
        let policy = slot.latest();
        let ev = evaluator.clone();
        let run = tokio::task::spawn_blocking(move || -> Result<_> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .map_err(|e| Error::Config { field: "threads".into(), problem: e.to_string() })?;
            pool.install(|| {
                let round = ev.round(&policy)?;
                Ok((round, policy))
            })
        });
        let (round, policy) = tokio::select! {
            r = run => match r {
                Ok(Ok(x)) => x,
                Ok(Err(e)) => break Err(e),
                Err(e) => break Err(Error::Config { field: "evaluator".into(), problem: e.to_string() }),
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
        // the closed-loop cases once the policy also discriminates (qualification, ROAD.md).
        let checks = if converged {
            let (ev, p) = (evaluator.clone(), policy.clone());
            match tokio::task::spawn_blocking(move || -> Result<_> {
                let c = ev.config();
                let disc = if c.discrimination { Some(ev.discrimination(&p)?) } else { None };
                let drive = if c.qualification {
                    let closed_loop = disc.as_ref().is_some_and(|d| d.passed);
                    Some(ev.driving_test(&p, closed_loop)?)
                } else {
                    None
                };
                Ok((disc, drive))
            })
            .await
            {
                Ok(Ok(x)) => x,
                Ok(Err(e)) => break Err(e),
                Err(e) => break Err(Error::Config { field: "evaluator".into(), problem: e.to_string() }),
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
        for (name, now) in [
            ("converged", round.passed),
            ("discriminated", evaluation.discriminated == Some(true)),
            ("qualified", evaluation.qualified == Some(true)),
        ] {
            if now && !reached.contains(&name) {
                reached.push(name);
                evaluation.milestones.push(name.to_owned());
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
    let _ = stop_tx.send(true);
    follower.abort();
    result
}
