//! `genepi health`: asks a server's gRPC health service whether it is serving, or a role's metrics
//! endpoint whether it answers (for container health checks, where no `grpc_health_probe` or `curl`
//! is installed). Without a URL it checks what this container's environment says it serves.

use crate::access::ClientAccess;
use anyhow::{Result, anyhow, bail};
use std::net::SocketAddr;
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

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

/// What to check.
#[derive(Debug, Clone, PartialEq, Eq)]
enum Target {
    /// A gRPC server's health service.
    Grpc(String),
    /// A metrics endpoint: `GET path` must answer 200.
    Metrics { addr: String, path: String },
}

/// The address a server listening on `listen` is reached at from this host (an unspecified address
/// means every interface, so loopback).
fn local(listen: SocketAddr) -> SocketAddr {
    if listen.ip().is_unspecified() {
        let ip: std::net::IpAddr =
            if listen.is_ipv4() { std::net::Ipv4Addr::LOCALHOST.into() } else { std::net::Ipv6Addr::LOCALHOST.into() };
        SocketAddr::new(ip, listen.port())
    } else {
        listen
    }
}

/// The target of a URL: `/metrics` (or any other path) is an HTTP endpoint, none a gRPC server.
fn parse_url(url: &str) -> Result<Target> {
    let url = &crate::flags::with_scheme(url);
    let rest = url
        .strip_prefix("http://")
        .or_else(|| url.strip_prefix("https://"))
        .ok_or_else(|| anyhow!("URL {url:?}: expected host:port, http://host:port or https://host:port"))?;
    match rest.split_once('/') {
        Some((addr, path)) if !path.is_empty() => {
            if url.starts_with("https://") {
                bail!("URL {url:?}: metrics endpoints are plain http://");
            }
            Ok(Target::Metrics { addr: addr.to_owned(), path: format!("/{path}") })
        }
        _ => Ok(Target::Grpc(url.trim_end_matches('/').to_owned())),
    }
}

/// The target the environment names (`var` looks a variable up), TLS when the server has a
/// certificate (`GENEPI_TLS_CERT`).
fn from_env(var: impl Fn(&str) -> Option<String>) -> Result<Target> {
    let tls = var("GENEPI_TLS_CERT").is_some();
    for name in ["GENEPI_REPLAY_LISTEN", "GENEPI_LEARNER_LISTEN", "GENEPI_POLICY_LISTEN"] {
        if let Some(v) = var(name) {
            let listen: SocketAddr = v.parse().map_err(|e| anyhow!("{name}={v:?}: not an address: {e}"))?;
            let a = local(listen);
            // A certificate names host names, not loopback addresses: ask as `localhost`.
            let url = if tls { format!("https://localhost:{}", a.port()) } else { format!("http://{a}") };
            return Ok(Target::Grpc(url));
        }
    }
    if let Some(v) = var("GENEPI_METRICS_LISTEN") {
        let listen: SocketAddr = v.parse().map_err(|e| anyhow!("GENEPI_METRICS_LISTEN={v:?}: not an address: {e}"))?;
        return Ok(Target::Metrics { addr: local(listen).to_string(), path: "/metrics".into() });
    }
    bail!(
        "nothing to check: give a URL, or set one of GENEPI_REPLAY_LISTEN, GENEPI_LEARNER_LISTEN, \
         GENEPI_POLICY_LISTEN, GENEPI_METRICS_LISTEN"
    )
}

/// Exits successfully when the server answers SERVING (or the metrics endpoint answers 200).
pub fn run(args: &HealthArgs) -> Result<()> {
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        return Err(anyhow!("--timeout-s must be a positive number of seconds, got {}", args.timeout_s));
    }
    let target = match &args.url {
        Some(url) => parse_url(url)?,
        None => from_env(|k| std::env::var(k).ok().filter(|v| !v.is_empty()))?,
    };
    let timeout = Duration::from_secs_f64(args.timeout_s);
    let rt = genepi_run::runtime::current_thread()?;
    rt.block_on(async {
        match target {
            Target::Grpc(url) => grpc(args, &url, timeout).await,
            Target::Metrics { addr, path } => {
                let what = format!("http://{addr}{path}");
                tokio::time::timeout(timeout, genepi_run::metrics::http::check(&addr, &path))
                    .await
                    .map_err(|_| anyhow!("{what}: no answer within {} s", args.timeout_s))??;
                println!("{what}: OK");
                Ok(())
            }
        }
    })
}

async fn grpc(args: &HealthArgs, url: &str, timeout: Duration) -> Result<()> {
    let peer = args.access.options()?.peer(url).map_err(|e| anyhow!(e))?;
    let mut c = HealthClient::new(peer.channel);
    let ask = c.check(HealthCheckRequest { service: args.service.clone() });
    let answer = tokio::time::timeout(timeout, ask)
        .await
        .map_err(|_| anyhow!("{url}: no answer within {} s", args.timeout_s))?
        .map_err(|e| anyhow!("{url}: {}", e.message()))?;
    let status = ServingStatus::try_from(answer.into_inner().status).unwrap_or(ServingStatus::Unknown);
    match status {
        ServingStatus::Serving => {
            println!("{url}: SERVING");
            Ok(())
        }
        other => Err(anyhow!("{url}: {}", other.as_str_name())),
    }
}

#[cfg(test)]
mod tests {
    use super::{Target, from_env, parse_url};
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn urls_name_a_grpc_server_or_a_metrics_endpoint() {
        assert_eq!(parse_url("http://a:1").unwrap(), Target::Grpc("http://a:1".into()));
        assert_eq!(parse_url("https://a:1/").unwrap(), Target::Grpc("https://a:1".into()));
        assert_eq!(
            parse_url("http://a:9464/metrics").unwrap(),
            Target::Metrics { addr: "a:9464".into(), path: "/metrics".into() }
        );
        assert_eq!(parse_url("127.0.0.1:1").unwrap(), Target::Grpc("http://127.0.0.1:1".into()));
        assert!(parse_url("ftp://a:1").unwrap_err().to_string().contains("expected host:port"));
        assert!(parse_url("https://a:1/metrics").is_err());
    }

    #[test]
    fn without_a_url_the_environment_says_what_this_container_serves() {
        let servers = [("GENEPI_METRICS_LISTEN", "0.0.0.0:9464"), ("GENEPI_REPLAY_LISTEN", "0.0.0.0:50051")];
        assert_eq!(from_env(env(&servers)).unwrap(), Target::Grpc("http://127.0.0.1:50051".into()));
        let tls = [("GENEPI_LEARNER_LISTEN", "10.0.0.2:50052"), ("GENEPI_TLS_CERT", "/c.pem")];
        assert_eq!(from_env(env(&tls)).unwrap(), Target::Grpc("https://localhost:50052".into()));
        let actor = [("GENEPI_METRICS_LISTEN", "0.0.0.0:9464")];
        assert_eq!(
            from_env(env(&actor)).unwrap(),
            Target::Metrics { addr: "127.0.0.1:9464".into(), path: "/metrics".into() }
        );
        assert!(from_env(env(&[])).unwrap_err().to_string().contains("nothing to check"));
        let bad = from_env(env(&[("GENEPI_REPLAY_LISTEN", "nope")])).unwrap_err().to_string();
        assert!(bad.contains("GENEPI_REPLAY_LISTEN"), "{bad}");
    }
}
