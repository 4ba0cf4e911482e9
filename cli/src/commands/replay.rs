//! `genepi replay`: one replay shard (tables, samplers, rate limiters, checkpoints) over gRPC.

use anyhow::{Context, Result};
use genepi_replay::{RateLimiterConfig, ReplayServerConfig, SamplerConfig};
use std::net::SocketAddr;
use std::path::PathBuf;

/// Flags of `genepi replay` (each overrides the TOML file).
#[derive(clap::Args, Debug, Clone)]
pub struct ReplayArgs {
    /// Address to serve on.
    #[arg(long, env = "GENEPI_REPLAY_LISTEN", default_value = "127.0.0.1:50051", value_parser = crate::flags::parse_listen)]
    pub listen: SocketAddr,
    /// Its name in logs (`{hostname}` is replaced by the host name: `replay-{hostname}`).
    #[arg(long, env = "GENEPI_REPLAY_ID", default_value = "replay")]
    pub id: String,
    /// Prometheus metrics.
    #[command(flatten)]
    pub metrics: crate::flags::MetricsArgs,
    /// TOML file of the shard: `tables = [...]`, `checkpoint_dir`, `checkpoint_interval_s`, ...
    #[arg(long, env = "GENEPI_REPLAY_CONFIG")]
    pub config: Option<PathBuf>,
    /// This shard is one of N: without `--config`, the run's default table (as `genepi train` makes
    /// it) with capacity, minimum size to sample and error buffer divided by N, as `genepi launch`
    /// splits them.
    #[arg(long, env = "GENEPI_REPLAY_SHARDS", conflicts_with = "config")]
    pub shards: Option<usize>,
    /// Tables: a name (`shared`) or a numbered pattern (`agent-*:10`), comma-separated.
    #[arg(long, value_delimiter = ',', env = "GENEPI_REPLAY_TABLES")]
    pub tables: Vec<String>,
    /// Items per table.
    #[arg(long)]
    pub capacity: Option<usize>,
    /// `uniform` or `prioritized` (α 0.6, β 0.4).
    #[arg(long, value_parser = clap::builder::ValueParser::new(str::parse::<SamplerConfig>))]
    pub sampler: Option<SamplerConfig>,
    /// Samples wait until a table holds this many items.
    #[arg(long)]
    pub min_size: Option<u64>,
    /// Target samples per inserted item (0: no ratio).
    #[arg(long)]
    pub samples_per_insert: Option<f64>,
    /// Half-width of the allowed band, in samples.
    #[arg(long)]
    pub error_buffer: Option<f64>,
    /// Checkpoint directory (restored at start, written at SIGTERM).
    #[arg(long, env = "GENEPI_REPLAY_CHECKPOINT_DIR")]
    pub checkpoint_dir: Option<PathBuf>,
    /// Seconds between periodic checkpoints (0: only on request and at shutdown).
    #[arg(long)]
    pub checkpoint_interval_s: Option<f64>,
    /// Sampler seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Memory the shard may plan for, MiB (default 4096): tables full plus sample-stream buffers.
    #[arg(long, env = "GENEPI_REPLAY_MEMORY_BUDGET_MIB")]
    pub memory_budget_mib: Option<u64>,
    /// Token and TLS.
    #[command(flatten)]
    pub access: crate::access::ServerAccess,
}

impl ReplayArgs {
    /// The shard's config: the file, then the flags.
    pub fn resolve(&self) -> Result<ReplayServerConfig> {
        let mut cfg: ReplayServerConfig = match &self.config {
            Some(p) => {
                let text = std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
                toml::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
            }
            None => match self.shards {
                Some(0) => anyhow::bail!("--shards must be at least 1"),
                Some(n) => genepi_run::plan::replay_server_config(&genepi_run::Config::default(), n, None),
                None => ReplayServerConfig::default(),
            },
        };
        let template = cfg.tables.first().cloned().unwrap_or_default();
        if !self.tables.is_empty() {
            let named = |t: &String| template.named(t).map_err(|e| anyhow::anyhow!("--tables {e}"));
            cfg.tables = self.tables.iter().map(named).collect::<Result<_>>()?;
        }
        for spec in &mut cfg.tables {
            if let Some(c) = self.capacity {
                spec.capacity = c;
            }
            if let Some(s) = &self.sampler {
                spec.sampler = s.clone();
            }
            let rl: &mut RateLimiterConfig = &mut spec.rate_limiter;
            if let Some(m) = self.min_size {
                rl.min_size_to_sample = m;
            }
            if let Some(r) = self.samples_per_insert {
                rl.samples_per_insert = (r != 0.0).then_some(r);
            }
            if let Some(e) = self.error_buffer {
                rl.error_buffer = e;
            }
        }
        if let Some(d) = &self.checkpoint_dir {
            cfg.checkpoint_dir = Some(d.clone());
        }
        if let Some(i) = self.checkpoint_interval_s {
            cfg.checkpoint_interval_s = i;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        if let Some(m) = self.memory_budget_mib {
            cfg.memory_budget_mib = m;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// Runs `genepi replay` until SIGINT or SIGTERM.
pub fn run(args: &ReplayArgs) -> Result<()> {
    let cfg = args.resolve()?;
    let id = genepi_run::logging::expand_id(&args.id).map_err(|e| anyhow::anyhow!("--id: {e}"))?;
    Ok(genepi_run::roles::replay(&cfg, &id, args.listen, &args.access.options()?, args.metrics.metrics_listen)?)
}
