//! `genepi health`: asks a server's gRPC health service whether it is serving, or a role's metrics
//! endpoint whether it answers (for container health checks, where no `grpc_health_probe` or `curl`
//! is installed). Without a URL it checks what this container's environment says it serves.

use crate::access::ClientAccess;
use anyhow::{Result, bail};
use genepi_run::health::Target;
use std::time::Duration;

/// Flags of `genepi health`.
#[derive(clap::Args, Debug, Clone)]
pub struct HealthArgs {
    /// The server: `http://host:port` (or `https://` with `--tls-ca`) asks its gRPC health service;
    /// `http://host:port/metrics` asks a metrics endpoint. Without one: the first of
    /// `GENEPI_REPLAY_LISTEN`, `GENEPI_LEARNER_LISTEN`, `GENEPI_POLICY_LISTEN` (gRPC) and
    /// `GENEPI_METRICS_LISTEN` (metrics) set in the environment, on this host.
    pub url: Option<String>,
    /// The service to ask about (`genepi.v1.Replay`, ...); empty: the server as a whole.
    #[arg(long, default_value = "")]
    pub service: String,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 3.0)]
    pub timeout_s: f64,
    /// TLS (health needs no token).
    #[command(flatten)]
    pub access: ClientAccess,
}

/// Exits successfully when the server answers SERVING (or the metrics endpoint answers 200).
pub fn run(args: &HealthArgs) -> Result<()> {
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        bail!("--timeout-s must be a positive number of seconds, got {}", args.timeout_s);
    }
    let target = match &args.url {
        Some(url) => Target::parse(url)?,
        None => Target::from_env(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))?,
    };
    let client = args.access.options()?;
    let rt = genepi_run::runtime::current_thread()?;
    let answer = rt.block_on(target.check(&args.service, &client, Duration::from_secs_f64(args.timeout_s)))?;
    println!("{answer}");
    Ok(())
}
