//! The roles as processes (`genepi replay`, `learner`, `actor`, `evaluator`): each on its own
//! runtime, its peers reached over TCP, its metrics served when asked, until it stops by its own rule
//! or on SIGINT/SIGTERM.

use crate::error::{Error, Result};
use crate::runtime::build as runtime;
use crate::shutdown::signal;
use genepi_actor::role::{ActorRoleConfig, run_actor};
use genepi_learner::config::LearnerRoleConfig;
use genepi_learner::summary::{StopReason, Summary};
use genepi_proto::access::ClientOptions;
use genepi_proto::access::ServerOptions;
use genepi_qualify::role::{EvaluatorRoleConfig, run_evaluator};
use genepi_replay::{ClientConfig, ReplayServerConfig, ShardedClient, TableSet};
use std::net::SocketAddr;
use std::sync::Arc;

/// What a role process reaches and serves besides its role's config.
#[derive(Debug, Clone)]
pub struct Peers {
    /// Replay shards (`http://host:port`); none for the evaluator.
    pub replay: Vec<String>,
    /// The learner (`http://host:port`); none for the learner itself.
    pub learner: Option<String>,
    /// Its token and TLS towards them.
    pub client: ClientOptions,
    /// Where to serve its Prometheus metrics, if anywhere.
    pub metrics: Option<SocketAddr>,
}

impl Peers {
    fn learner_url(&self) -> Result<&str> {
        self.learner.as_deref().ok_or_else(|| Error::Flag { flag: "--learner".into(), problem: "not given".into() })
    }

    fn learner_peer(&self) -> Result<genepi_proto::access::Peer> {
        let url = self.learner_url()?;
        self.client.peer(url).map_err(|problem| Error::Flag { flag: format!("--learner {url}"), problem })
    }
}

/// Runs a learner serving on `listen` over the shards of `peers` until it stops by its rule or on a
/// signal; its summary. A learner that stopped on an error is an error.
pub fn learner(cfg: LearnerRoleConfig, listen: SocketAddr, peers: &Peers) -> Result<Summary> {
    cfg.server.warn_if_open(listen, "this learner");
    runtime("genepi-io")?.block_on(async {
        let replay = ShardedClient::connect_lazy(&peers.replay, ClientConfig::default(), &peers.client)?;
        let bound = || format!("binding {listen}");
        let listener = tokio::net::TcpListener::bind(listen).await.map_err(Error::system(bound()))?;
        let local = listener.local_addr().map_err(Error::system(bound()))?;
        tracing::info!(listen = %local, shards = peers.replay.len(), agents = cfg.agents, sharing = %cfg.sharing, "learner serving");
        let registry = crate::metrics::http::start(peers.metrics).await?;
        let (started, handle) = tokio::sync::oneshot::channel::<genepi_learner::role::LearnerHandle>();
        tokio::spawn(async move {
            if let Ok(h) = handle.await {
                crate::metrics::sources::learner(&registry, h.shared);
                crate::metrics::sources::policy(&registry, h.policy);
            }
        });
        let s = genepi_learner::role::run(cfg, replay, listener, signal(), Some(started)).await?;
        let stopped_by = s.stopped_by.map_or("", |r| r.name());
        tracing::info!(stopped_by, converged = s.converged, time_to_convergence_s = ?s.time_to_convergence_s, learner_steps = s.learner_steps, "learner done");
        if s.stopped_by == Some(StopReason::Error) {
            return Err(Error::Ended { role: "the learner".into(), problem: "stopped on an error".into() });
        }
        Ok(s)
    })
}

/// Runs an actor against the learner and shards of `peers` until a signal.
pub fn actor(cfg: ActorRoleConfig, peers: &Peers) -> Result<()> {
    let (id, agents) = (cfg.id.clone(), cfg.agents);
    runtime("genepi-io")?.block_on(async {
        crate::metrics::sources::actor(&*crate::metrics::http::start(peers.metrics).await?, &id, cfg.stats.clone());
        let replay = ShardedClient::connect_lazy(&peers.replay, ClientConfig::default(), &peers.client)?;
        let learner = peers.learner_peer()?;
        tracing::info!(actor = %id, agents, learner = %peers.learner_url()?, "actor starting; waiting for parameters");
        run_actor(cfg, learner, replay, signal()).await?;
        Ok(())
    })
}

/// Runs the evaluator against the learner of `peers` until a signal.
pub fn evaluator(cfg: EvaluatorRoleConfig, peers: &Peers) -> Result<()> {
    runtime("genepi-io")?.block_on(async {
        crate::metrics::sources::evaluator(&*crate::metrics::http::start(peers.metrics).await?, cfg.stats.clone());
        let learner = peers.learner_peer()?;
        tracing::info!(learner = %peers.learner_url()?, "evaluator starting; waiting for parameters");
        run_evaluator(cfg, learner, signal()).await?;
        Ok(())
    })
}

/// Runs a replay shard named `id` serving `cfg`'s tables on `listen` until a signal, its metrics on
/// `metrics` when given; it restores from and writes its checkpoints as `cfg` says.
pub fn replay(
    cfg: &ReplayServerConfig,
    id: &str,
    listen: SocketAddr,
    access: &ServerOptions,
    metrics: Option<SocketAddr>,
) -> Result<()> {
    access.warn_if_open(listen, "this replay shard");
    let tables = Arc::new(TableSet::open(cfg)?);
    runtime("genepi-io")?.block_on(async {
        let bound = || format!("binding {listen}");
        let listener = tokio::net::TcpListener::bind(listen).await.map_err(Error::system(bound()))?;
        let local = listener.local_addr().map_err(Error::system(bound()))?;
        crate::metrics::sources::replay(&*crate::metrics::http::start(metrics).await?, id, tables.clone());
        let names: Vec<String> = tables.iter().map(|t| t.name().to_owned()).collect();
        tracing::info!(
            listen = %local,
            tables = ?names,
            planned_mib = cfg.memory_bytes()?.div_ceil(1 << 20),
            budget_mib = cfg.memory_budget_mib,
            "replay shard serving"
        );
        genepi_replay::serve(cfg, tables, access, listener, signal()).await?;
        tracing::info!("replay shard stopped");
        Ok(())
    })
}
