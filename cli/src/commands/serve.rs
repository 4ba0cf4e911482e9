//! `genepi serve`: the policy service over a saved policy.

use anyhow::{Context, Result, anyhow};
use genepi_policy::service::{PolicyService, serve};
use std::net::SocketAddr;
use std::path::PathBuf;

/// Flags of `genepi serve`.
#[derive(clap::Args, Debug, Clone)]
pub struct ServeArgs {
    /// A `policy.safetensors` written by `genepi train`, or a learner checkpoint (`learner.safetensors`).
    #[arg(long, env = "GENEPI_CHECKPOINT")]
    pub checkpoint: PathBuf,
    /// Address to serve on.
    #[arg(long, env = "GENEPI_POLICY_LISTEN", default_value = "127.0.0.1:50053", value_parser = crate::flags::parse_listen)]
    pub listen: SocketAddr,
    /// Refuse a policy that reads another observation layout than this one (1, 2 or 3), for clients that
    /// build one layout's zone speeds; default: serve the policy's own layout (`Describe` reports it).
    #[arg(long, env = "GENEPI_OBSERVATION_LAYOUT", value_parser = parse_layout)]
    pub observation_layout: Option<genepi_sim::Layout>,
    /// The safety envelope.
    #[command(flatten)]
    pub envelope: crate::flags::EnvelopeArg,
    /// Token and TLS.
    #[command(flatten)]
    pub access: crate::access::PolicyServerAccess,
    /// Prometheus metrics.
    #[command(flatten)]
    pub metrics: crate::flags::MetricsArgs,
}

fn parse_layout(s: &str) -> Result<genepi_sim::Layout, String> {
    genepi_sim::Layout::try_from(s.parse::<u32>().map_err(|e| format!("{s:?}: {e}"))?)
}

/// Runs `genepi serve` until SIGINT or SIGTERM.
pub fn run(args: &ServeArgs) -> Result<()> {
    let access = args.access.options()?;
    let mut set = genepi_learner::checkpoint::load_policy(&args.checkpoint, args.observation_layout)?;
    args.envelope.apply(&mut set);
    let (version, sharing, layout, envelope) = (set.version, set.sharing(), set.layout(), set.envelope().is_some());
    let rt = genepi_run::runtime::build("genepi-io")?;
    rt.block_on(async {
        let listener = tokio::net::TcpListener::bind(args.listen).await.with_context(|| format!("binding {}", args.listen))?;
        tracing::info!(listen = %listener.local_addr()?, version, %sharing, layout = %layout, envelope, checkpoint = %args.checkpoint.display(), "policy service serving");
        let service = PolicyService::fixed(set);
        genepi_run::metrics::sources::policy(&*args.metrics.start().await?, service.stats());
        serve(service, &access, listener, genepi_run::shutdown::signal()).await.map_err(|e| anyhow!(e))?;
        tracing::info!("policy service stopped");
        Ok(())
    })
}
