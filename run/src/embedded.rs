//! `genepi train`: every role of the system in one process — replay shards, the learner (with its
//! `Learner` and `Policy` services), the actors and the evaluator — joined by in-process gRPC
//! channels. The bytes on those channels are the same HTTP/2 and protobuf as between processes, so the
//! embedded default and distributed runs (`genepi launch`, containers) share one code path.
//!
//! [`crate::lockstep`] is the deterministic alternative for tests and reproducible experiments: the
//! same actor, table and learner types taking turns on one thread.
//!
//! Shutdown order: the learner stops first (its rule, the time limit or an error) and writes the run
//! folder; then the actors and the evaluator are told to stop (an actor flushes what replay will still
//! take); the shards stop last, so that nothing an actor sends while stopping meets a closed table.

use crate::config::Config;
use crate::error::{Error, Result};
use crate::metrics::{Registry, sources};
use crate::plan::{RunPlan, ShardPlan, plan};
use genepi_actor::role::{ActorRoleConfig, run_actor};
use genepi_actor::stats::ActorStats;
use genepi_learner::role::{self, LearnerHandle, LearnerRoleConfig};
use genepi_learner::summary::Summary;
use genepi_proto::access::Peer;
use genepi_proto::grpc::{InProcessConnector, Incoming, in_process};
use genepi_proto::{Milestone, pb};
use genepi_qualify::role::{EvaluatorRoleConfig, run_evaluator};
use genepi_replay::{ClientConfig, ShardedClient, TableSet, serve};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::transport::Channel;

/// Live figures for progress displays.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    /// Seconds since the learner started.
    pub elapsed_s: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Agent decisions reported by the actors.
    pub decisions: u64,
    /// Items over every replay table.
    pub replay_size: usize,
    /// Latest evaluation round.
    pub latest: Option<pb::EvaluationReport>,
    /// The furthest milestone reached; none while still training.
    pub milestone: Option<Milestone>,
}

/// Trains as `cfg` says and writes the run folder `out` (config.toml, metrics.csv,
/// policy.safetensors, summary.json). `on_progress` is called about five times a second.
pub fn train(cfg: &Config, out: &Path, on_progress: impl FnMut(&Progress)) -> Result<Summary> {
    train_with(cfg, out, &TrainOptions::default(), on_progress)
}

/// What `genepi train` adds to a plain [`train`].
#[derive(Debug, Clone, Default)]
pub struct TrainOptions {
    /// Serve every role's Prometheus metrics here.
    pub metrics: Option<std::net::SocketAddr>,
    /// Checkpoint the learner and the shards into the run folder this often (and when the run stops),
    /// so that it can be resumed.
    pub checkpoint_every_s: Option<f64>,
    /// Continue the run in `out` from those checkpoints (at the learner's step and version, with the
    /// shards' tables), appending to its metrics.csv.
    pub resume: bool,
    /// Stop on SIGINT (Ctrl-C) or SIGTERM as the learner role does: the learner writes its checkpoint,
    /// policy and summary (stopped by `shutdown`), then the rest stops; a second signal ends the process
    /// at once (status 130).
    pub stop_on_signal: bool,
}

/// [`train`] with `opts`.
pub fn train_with(
    cfg: &Config,
    out: &Path,
    opts: &TrainOptions,
    on_progress: impl FnMut(&Progress),
) -> Result<Summary> {
    let mut plan = plan(cfg)?.with_run_dir(out);
    if let Some(every_s) = opts.checkpoint_every_s {
        plan = plan.with_checkpoints(out, every_s);
    }
    if opts.resume {
        if opts.checkpoint_every_s.is_none() {
            return Err(Error::Flag {
                flag: "--resume".into(),
                problem: "resuming a run needs its checkpoints".into(),
            });
        }
        plan.learner.resume = true;
    }
    crate::runtime::build("genepi-io")?.block_on(async {
        let registry = crate::metrics::http::start(opts.metrics).await?;
        let until = async {
            if !opts.stop_on_signal {
                return std::future::pending().await;
            }
            crate::shutdown::signal().await;
            tracing::warn!(
                "stopping: the learner writes its checkpoint, policy and summary (a second signal ends at once)"
            );
            tokio::spawn(async {
                crate::shutdown::signal().await;
                std::process::exit(130);
            });
        };
        run_plan(plan, &registry, until, on_progress).await
    })
}

/// Runs every part of `plan` in this process (inside a tokio runtime) until the learner stops by its
/// rule or `until` resolves (then the learner is stopped, as a learner role asked to stop), registering
/// each part's metrics with `registry`.
pub async fn run_plan(
    plan: RunPlan,
    registry: &Registry,
    until: impl Future<Output = ()>,
    mut on_progress: impl FnMut(&Progress),
) -> Result<Summary> {
    if let Some(out) = &plan.learner.run_dir {
        std::fs::create_dir_all(out).map_err(Error::io("creating run folder", out))?;
    }
    let mut shards = Vec::new();
    for shard in plan.shards {
        let s = LocalShard::start(shard)?;
        sources::replay(registry, &s.id, s.tables.clone());
        shards.push(s);
    }
    let replay = replay_client(&shards, ClientConfig::default());
    let mut learner = LocalLearner::start(plan.learner, replay.clone()).await?;
    sources::learner(registry, learner.handle.shared.clone());
    sources::policy(registry, learner.handle.policy.clone());
    let mut actors = Vec::new();
    for a in plan.actors {
        sources::actor(registry, &a.id, a.stats.clone());
        actors.push(start_actor(a, learner.peer(), replay.clone()));
    }
    sources::evaluator(registry, plan.evaluator.stats.clone());
    let evaluator = start_evaluator(plan.evaluator, learner.peer());

    let shared = learner.handle.shared.clone();
    tokio::pin!(until);
    let summary = loop {
        tokio::select! {
            r = learner.finished() => break r?,
            () = &mut until => break learner.stop().await?,
            _ = tokio::time::sleep(Duration::from_millis(200)) => {
                on_progress(&Progress {
                    elapsed_s: shared.counters.elapsed_s(),
                    learner_steps: shared.counters.steps.load(Ordering::Relaxed),
                    decisions: shared.counters.decisions.load(Ordering::Relaxed),
                    replay_size: shards.iter().flat_map(|s| s.tables.iter().map(|t| t.size())).sum(),
                    latest: shared.record.latest_evaluation(),
                    milestone: shared.record.summary().furthest(),
                });
            }
        }
    };
    // The learner has written the run folder; the actors and the evaluator stop next, the shards last.
    for a in &mut actors {
        a.request_stop();
    }
    for a in actors {
        if let Err(e) = a.stop().await {
            tracing::warn!(error = %e, "an actor ended with an error");
        }
    }
    if let Err(e) = evaluator.stop().await {
        tracing::warn!(error = %e, "the evaluator ended with an error");
    }
    for s in shards {
        if let Err(e) = s.stop().await {
            tracing::warn!(error = %e, "a replay shard ended with an error");
        }
    }
    Ok(summary)
}

/// How long a stopped part of the run may take to end.
const STOP_WITHIN: Duration = Duration::from_secs(10);

/// A replay shard served in this process over an in-process channel.
#[derive(Debug)]
pub struct LocalShard {
    /// Its name.
    pub id: String,
    /// Its tables, live.
    pub tables: Arc<TableSet>,
    connector: InProcessConnector,
    stop: oneshot::Sender<()>,
    task: JoinHandle<genepi_replay::Result<()>>,
}

impl LocalShard {
    /// Opens the shard's tables and serves them (inside a tokio runtime).
    pub fn start(shard: ShardPlan) -> Result<Self> {
        let tables = Arc::new(TableSet::open(&shard.server)?);
        let (incoming, connector) = in_process();
        let (stop, stopped) = oneshot::channel::<()>();
        let t = tables.clone();
        let task = tokio::spawn(async move {
            serve(&shard.server, t, &Default::default(), incoming, async {
                let _ = stopped.await;
            })
            .await
        });
        Ok(Self { id: shard.id, tables, connector, stop, task })
    }

    /// A new channel to it.
    pub fn channel(&self) -> Channel {
        self.connector.channel()
    }

    /// Stops serving (checkpointing when it is configured to) and waits for it to end.
    pub async fn stop(self) -> Result<()> {
        let _ = self.stop.send(());
        let id = self.id;
        tokio::time::timeout(STOP_WITHIN, self.task)
            .await
            .map_err(|_| Error::Stuck { role: id.clone(), within: STOP_WITHIN })?
            .map_err(|e| Error::Ended { role: id.clone(), problem: e.to_string() })?
            .map_err(|e| Error::role(id, e))
    }
}

/// A sharded client of `shards`, in their order.
pub fn replay_client(shards: &[LocalShard], cfg: ClientConfig) -> ShardedClient {
    ShardedClient::from_channels(shards.iter().map(|s| (format!("in-process-{}", s.id), s.channel())).collect(), cfg)
}

/// A learner served in this process over an in-process channel.
#[derive(Debug)]
pub struct LocalLearner {
    /// Its shared state and service counters.
    pub handle: LearnerHandle,
    channel: Channel,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<genepi_learner::Result<Summary>>,
}

impl LocalLearner {
    /// Starts the learner over `replay`, served on an in-process channel, and waits until its services
    /// are up.
    pub async fn start(cfg: LearnerRoleConfig, replay: ShardedClient) -> Result<Self> {
        let (incoming, connector) = in_process();
        Self::serve(cfg, replay, incoming.into(), connector.channel()).await
    }

    /// [`LocalLearner::start`] on a TCP listener (its [`peer`](Self::peer)s connect to its address, so
    /// that they find a learner restarted there).
    pub async fn start_tcp(cfg: LearnerRoleConfig, replay: ShardedClient, listener: TcpListener) -> Result<Self> {
        let addr = listener.local_addr().map_err(Error::system("reading the learner's listening address"))?;
        let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
            .map_err(|e| Error::Flag { flag: format!("learner address {addr}"), problem: e.to_string() })?
            .connect_lazy();
        Self::serve(cfg, replay, listener.into(), channel).await
    }

    async fn serve(
        cfg: LearnerRoleConfig,
        replay: ShardedClient,
        incoming: Incoming,
        channel: Channel,
    ) -> Result<Self> {
        let (stop, stopped) = oneshot::channel::<()>();
        let (started, handle) = oneshot::channel();
        let task = tokio::spawn(role::run(
            cfg,
            replay,
            incoming,
            async {
                let _ = stopped.await;
            },
            Some(started),
        ));
        match handle.await {
            Ok(handle) => Ok(Self { handle, channel, stop: Some(stop), task }),
            // It ended before its services came up: its own error says why.
            Err(_) => Err(match task.await {
                Ok(Err(e)) => Error::role("the learner failed to start", e),
                Ok(Ok(_)) => Error::Ended { role: "the learner".into(), problem: "stopped before it started".into() },
                Err(e) => Error::Ended { role: "the learner".into(), problem: e.to_string() },
            }),
        }
    }

    /// A client connection to its `Learner` and `Policy` services.
    pub fn peer(&self) -> Peer {
        Peer::open(self.channel.clone())
    }

    /// Its learner steps so far.
    pub fn steps(&self) -> u64 {
        self.handle.shared.counters.steps.load(Ordering::Relaxed)
    }

    /// Waits until it stops by its own rule (a milestone, the time limit, an error); cancel-safe.
    pub async fn finished(&mut self) -> Result<Summary> {
        (&mut self.task)
            .await
            .map_err(|e| Error::Ended { role: "the learner".into(), problem: e.to_string() })?
            .map_err(|e| Error::role("the learner", e))
    }

    /// Asks it to stop and waits for its summary (it writes its checkpoint and run folder first).
    pub async fn stop(mut self) -> Result<Summary> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        tokio::time::timeout(2 * STOP_WITHIN, self.finished())
            .await
            .map_err(|_| Error::Stuck { role: "the learner".into(), within: 2 * STOP_WITHIN })?
    }
}

/// An actor or the evaluator running in this process until stopped.
#[derive(Debug)]
pub struct LocalRole<T, E = genepi_actor::Error> {
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<std::result::Result<T, E>>,
}

impl<T, E: std::error::Error + Send + Sync + 'static> LocalRole<T, E> {
    /// Asks it to stop without waiting (so that several can stop at once).
    pub fn request_stop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }

    /// Asks it to stop and waits for what it returns.
    pub async fn stop(mut self) -> Result<T> {
        self.request_stop();
        tokio::time::timeout(STOP_WITHIN, self.task)
            .await
            .map_err(|_| Error::Stuck { role: "a role".into(), within: STOP_WITHIN })?
            .map_err(|e| Error::Ended { role: "a role".into(), problem: e.to_string() })?
            .map_err(|e| Error::role("a role", e))
    }
}

fn spawn_role<T: Send + 'static, E: Send + 'static>(
    run: impl FnOnce(oneshot::Receiver<()>) -> BoxFuture<std::result::Result<T, E>>,
) -> LocalRole<T, E> {
    let (stop, stopped) = oneshot::channel::<()>();
    LocalRole { stop: Some(stop), task: tokio::spawn(run(stopped)) }
}

type BoxFuture<T> = std::pin::Pin<Box<dyn std::future::Future<Output = T> + Send>>;

/// Starts an actor following `learner` and inserting into `replay`; it returns its counters.
pub fn start_actor(cfg: ActorRoleConfig, learner: Peer, replay: ShardedClient) -> LocalRole<Arc<ActorStats>> {
    spawn_role(move |stopped| {
        Box::pin(run_actor(cfg, learner, replay, async {
            let _ = stopped.await;
        }))
    })
}

/// Starts the evaluator following `learner`.
pub fn start_evaluator(cfg: EvaluatorRoleConfig, learner: Peer) -> LocalRole<(), genepi_qualify::Error> {
    spawn_role(move |stopped| {
        Box::pin(run_evaluator(cfg, learner, async {
            let _ = stopped.await;
        }))
    })
}
