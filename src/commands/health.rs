//! `genepi health`: asks a server's gRPC health service whether it is serving (for container
//! health checks, where no `grpc_health_probe` is installed).

use crate::access::ClientAccess;
use anyhow::{Result, anyhow};
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

/// Flags of `genepi health`.
#[derive(clap::Args, Debug, Clone)]
pub struct HealthArgs {
    /// The server (`http://host:port`, or `https://` with `--tls-ca`).
    pub url: String,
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

/// Exits successfully when the server answers SERVING.
pub fn run(args: &HealthArgs) -> Result<()> {
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        return Err(anyhow!("--timeout-s must be a positive number of seconds, got {}", args.timeout_s));
    }
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async {
        let peer = args.access.options()?.peer(&args.url).map_err(|e| anyhow!(e))?;
        let mut c = HealthClient::new(peer.channel);
        let ask = c.check(HealthCheckRequest { service: args.service.clone() });
        let answer = tokio::time::timeout(Duration::from_secs_f64(args.timeout_s), ask)
            .await
            .map_err(|_| anyhow!("{}: no answer within {} s", args.url, args.timeout_s))?
            .map_err(|e| anyhow!("{}: {}", args.url, e.message()))?;
        let status = ServingStatus::try_from(answer.into_inner().status).unwrap_or(ServingStatus::Unknown);
        match status {
            ServingStatus::Serving => {
                println!("{}: SERVING", args.url);
                Ok(())
            }
            other => Err(anyhow!("{}: {}", args.url, other.as_str_name())),
        }
    })
}
