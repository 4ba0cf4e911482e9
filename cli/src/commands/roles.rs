//! The flags of the role commands (`genepi learner`, `genepi actor`, `genepi evaluator`) and the role
//! configs they resolve to; the processes themselves are `genepi_run::roles`.

use crate::access::{ClientAccess, ServerAccess};
use crate::run_flags::TrainArgs;
use anyhow::{Result, anyhow};
use genepi_actor::role::ActorRoleConfig;
use genepi_proto::access::ClientOptions;
use genepi_run::config::Config;
use genepi_run::plan;
use genepi_run::roles::{self, Peers};
use std::net::SocketAddr;
use std::path::PathBuf;

/// What the client roles (`genepi actor`, `genepi evaluator`) share: the run config they start from,
/// their token and TLS towards the learner, their metrics.
#[derive(clap::Args, Debug, Clone)]
pub struct RoleClientArgs {
    /// TOML run config (its road, traffic, motivation, observation and the role's own section).
    #[arg(long, env = "GENEPI_CONFIG")]
    pub config: Option<PathBuf>,
    /// The defaults the config starts from: `default` (the qualified driver) or `paper` (Table 2's setup).
    #[arg(long, env = "GENEPI_PROFILE", value_parser = clap::builder::ValueParser::new(str::parse::<genepi_run::config::Profile>))]
    pub profile: Option<genepi_run::config::Profile>,
    /// Token and TLS.
    #[command(flatten)]
    pub access: ClientAccess,
    /// Prometheus metrics.
    #[command(flatten)]
    pub metrics: crate::flags::MetricsArgs,
}

impl RoleClientArgs {
    /// The run config the flags name.
    fn load(&self) -> Result<Config> {
        Ok(Config::load_or_default(self.config.as_deref(), self.profile)?)
    }
}

/// Flags of `genepi learner`.
#[derive(clap::Args, Debug, Clone)]
pub struct LearnerArgs {
    /// Address to serve the Learner and Policy services on.
    #[arg(long, env = "GENEPI_LEARNER_LISTEN", default_value = "127.0.0.1:50052", value_parser = crate::flags::parse_listen)]
    pub listen: SocketAddr,
    /// Replay shards, comma-separated (`http://host:port`).
    #[arg(long, env = "GENEPI_REPLAY", value_delimiter = ',', required = true)]
    pub replay: Vec<String>,
    /// Where `learner.safetensors` is written (every few minutes and at shutdown).
    #[arg(long, env = "GENEPI_CHECKPOINT_DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Continue from the checkpoint in this directory (and keep checkpointing there).
    #[arg(long, env = "GENEPI_RESUME")]
    pub resume: Option<PathBuf>,
    /// With `--checkpoint-dir`: continue from the checkpoint there when it holds one, start afresh
    /// when it holds none (for orchestrators that restart a learner with one fixed command line).
    #[arg(long, env = "GENEPI_AUTO_RESUME", requires = "checkpoint_dir", conflicts_with = "resume")]
    pub auto_resume: bool,
    /// Seconds between checkpoints.
    #[arg(long, default_value_t = plan::CHECKPOINT_EVERY_S)]
    pub checkpoint_every_s: f64,
    /// Token and TLS of its server (the token is also presented to the replay shards).
    #[command(flatten)]
    pub access: ServerAccess,
    /// CA certificate (PEM) of `https://` replay shards.
    #[arg(long, env = "GENEPI_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// Prometheus metrics.
    #[command(flatten)]
    pub metrics: crate::flags::MetricsArgs,
    /// The training flags.
    #[command(flatten)]
    pub train: TrainArgs,
}

/// Runs `genepi learner` until it stops or SIGINT/SIGTERM.
pub fn learner(args: &LearnerArgs) -> Result<()> {
    // The stop rule is `genepi train`'s, with the same flags: qualification (or the time limit) unless
    // --stop-on-convergence, --stop-on-discrimination or --no-stop says otherwise.
    let cfg = args.train.resolve()?;
    let run_dir = args.train.out.clone();
    let (ckpt, resume) = genepi_run::folder::learner_checkpoints(
        args.resume.as_deref(),
        args.checkpoint_dir.as_deref(),
        args.auto_resume,
    );
    let mut lcfg = plan::plan(&cfg)?.learner;
    (lcfg.run_dir, lcfg.checkpoint_dir, lcfg.resume) = (run_dir, ckpt, resume);
    lcfg.checkpoint_every_s = args.checkpoint_every_s;
    lcfg.server = args.access.options()?;
    let token = genepi_run::access::learner_client_token(&lcfg.server);
    let client = ClientOptions { token, tls_ca: args.tls_ca.clone() };
    let peers = Peers { replay: args.replay.clone(), learner: None, client, metrics: args.metrics.metrics_listen };
    roles::learner(lcfg, args.listen, &peers)?;
    Ok(())
}

/// Flags of `genepi actor`.
#[derive(clap::Args, Debug, Clone)]
pub struct ActorArgs {
    /// The learner (`http://host:port`).
    #[arg(long, env = "GENEPI_LEARNER", required = true)]
    pub learner: String,
    /// Replay shards, comma-separated.
    #[arg(long, env = "GENEPI_REPLAY", value_delimiter = ',', required = true)]
    pub replay: Vec<String>,
    /// Road segments this actor drives.
    #[arg(long, env = "GENEPI_SEGMENTS", default_value_t = 1)]
    pub segments: usize,
    /// Vehicles (agents) per segment.
    #[arg(long, env = "GENEPI_VEHICLES", default_value_t = 10)]
    pub vehicles: usize,
    /// Agents in all (instead of segments × vehicles; spread over segments of at most `--vehicles`).
    #[arg(long, env = "GENEPI_ACTOR_AGENTS")]
    pub agents: Option<usize>,
    /// Exploration noise σ.
    #[arg(long, env = "GENEPI_SIGMA")]
    pub sigma: Option<f32>,
    /// Global id of its first agent (for `individual` sharing: which policies it drives).
    #[arg(long, env = "GENEPI_FIRST_AGENT", default_value_t = 0)]
    pub first_agent: u32,
    /// Its name in logs and reports (default: actor-<first agent>); `{hostname}` is replaced by the
    /// host name, so that replicas with one command line differ (`actor-{hostname}`).
    #[arg(long, env = "GENEPI_ACTOR_ID")]
    pub id: Option<String>,
    /// Seed of its roads and noise (default: from the run seed and its id, the formula of every
    /// actor of a run).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Its run config, token, TLS and metrics.
    #[command(flatten)]
    pub client: RoleClientArgs,
}

impl ActorArgs {
    /// Its id, `{hostname}` expanded.
    pub fn resolved_id(&self) -> Result<String> {
        match &self.id {
            Some(id) => genepi_run::logging::expand_id(id).map_err(|e| anyhow!("--id: {e}")),
            None => Ok(format!("actor-{}", self.first_agent)),
        }
    }
}

/// The actor role `args` describe: the config file's run seed, road and acting settings with the
/// flags applied, seeded by [`plan::actor_seed`] unless `--seed` says otherwise.
pub fn actor_config(args: &ActorArgs) -> Result<ActorRoleConfig> {
    let mut cfg = args.client.load()?;
    cfg.actor.max_vehicles_per_segment = args.vehicles;
    if let Some(s) = args.sigma {
        cfg.actor.sigma = s;
    }
    cfg.actor.validate()?;
    let agents = args.agents.unwrap_or(args.segments * args.vehicles);
    if agents == 0 {
        return Err(anyhow!("--agents (or --segments × --vehicles) must be at least 1"));
    }
    let mut a = plan::actor_role(&cfg, &args.resolved_id()?, args.first_agent, agents);
    if let Some(seed) = args.seed {
        a.seed = seed;
    }
    Ok(a)
}

/// Runs `genepi actor` until SIGINT/SIGTERM.
pub fn actor(args: &ActorArgs) -> Result<()> {
    let a = actor_config(args)?;
    let client = args.client.access.options()?;
    let metrics = args.client.metrics.metrics_listen;
    let peers = Peers { replay: args.replay.clone(), learner: Some(args.learner.clone()), client, metrics };
    Ok(roles::actor(a, &peers)?)
}

/// Flags of `genepi evaluator`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvaluatorArgs {
    /// The learner (`http://host:port`).
    #[arg(long, env = "GENEPI_LEARNER", required = true)]
    pub learner: String,
    /// Agents of the training scenario (default: the config's run.agents).
    #[arg(long, env = "GENEPI_AGENTS")]
    pub agents: Option<usize>,
    /// Seconds between rounds.
    #[arg(long)]
    pub eval_every_s: Option<f64>,
    /// Its run config, token, TLS and metrics.
    #[command(flatten)]
    pub client: RoleClientArgs,
}

/// Runs `genepi evaluator` until SIGINT/SIGTERM.
pub fn evaluator(args: &EvaluatorArgs) -> Result<()> {
    let mut cfg = args.client.load()?;
    if let Some(a) = args.agents {
        cfg.run.agents = a;
    }
    if let Some(e) = args.eval_every_s {
        cfg.eval.every_s = e;
    }
    let e = plan::evaluator_role_config(&cfg)?;
    let client = args.client.access.options()?;
    let metrics = args.client.metrics.metrics_listen;
    let peers = Peers { replay: Vec::new(), learner: Some(args.learner.clone()), client, metrics };
    Ok(roles::evaluator(e, &peers)?)
}
