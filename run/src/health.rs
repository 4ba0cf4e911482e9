//! Is a role serving? The target a URL or this container's environment names, asked over the gRPC
//! health service or the metrics endpoint (`genepi health`: container health checks, where no
//! `grpc_health_probe` or `curl` is installed).

use crate::error::{Error, Result};
use genepi_proto::access::ClientOptions;
use std::net::SocketAddr;
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

/// What to check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Target {
    /// A gRPC server's health service.
    Grpc(String),
    /// A metrics endpoint: `GET path` must answer 200.
    Metrics {
        /// `host:port`.
        addr: String,
        /// The path, `/metrics`.
        path: String,
    },
}

/// `url` with a scheme: `host:port` alone means plain `http://`.
pub fn with_scheme(url: &str) -> String {
    if url.contains("://") { url.to_owned() } else { format!("http://{url}") }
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

fn bad(flag: impl Into<String>, problem: impl Into<String>) -> Error {
    Error::Flag { flag: flag.into(), problem: problem.into() }
}

impl Target {
    /// The target of a URL: `/metrics` (or any other path) is an HTTP endpoint, none a gRPC server.
    pub fn parse(url: &str) -> Result<Target> {
        let url = &with_scheme(url);
        let rest = url
            .strip_prefix("http://")
            .or_else(|| url.strip_prefix("https://"))
            .ok_or_else(|| bad(format!("URL {url:?}"), "expected host:port, http://host:port or https://host:port"))?;
        match rest.split_once('/') {
            Some((addr, path)) if !path.is_empty() => {
                if url.starts_with("https://") {
                    return Err(bad(format!("URL {url:?}"), "metrics endpoints are plain http://"));
                }
                Ok(Target::Metrics { addr: addr.to_owned(), path: format!("/{path}") })
            }
            _ => Ok(Target::Grpc(url.trim_end_matches('/').to_owned())),
        }
    }

    /// The target the environment names (`var` looks a variable up): the first of
    /// `GENEPI_REPLAY_LISTEN`, `GENEPI_LEARNER_LISTEN`, `GENEPI_POLICY_LISTEN` (gRPC, TLS when the
    /// server has a certificate, `GENEPI_TLS_CERT`) and `GENEPI_METRICS_LISTEN`, on this host.
    pub fn from_env(var: impl Fn(&str) -> Option<String>) -> Result<Target> {
        let tls = var("GENEPI_TLS_CERT").is_some();
        let listen = |name: &str, v: &str| {
            v.parse::<SocketAddr>().map_err(|e| bad(format!("{name}={v:?}"), format!("not an address: {e}")))
        };
        for name in ["GENEPI_REPLAY_LISTEN", "GENEPI_LEARNER_LISTEN", "GENEPI_POLICY_LISTEN"] {
            if let Some(v) = var(name) {
                let a = local(listen(name, &v)?);
                // A certificate names host names, not loopback addresses: ask as `localhost`.
                let url = if tls { format!("https://localhost:{}", a.port()) } else { format!("http://{a}") };
                return Ok(Target::Grpc(url));
            }
        }
        if let Some(v) = var("GENEPI_METRICS_LISTEN") {
            let a = local(listen("GENEPI_METRICS_LISTEN", &v)?);
            return Ok(Target::Metrics { addr: a.to_string(), path: "/metrics".into() });
        }
        Err(bad(
            "URL",
            "none given and nothing to check in the environment: give one, or set one of GENEPI_REPLAY_LISTEN, \
             GENEPI_LEARNER_LISTEN, GENEPI_POLICY_LISTEN, GENEPI_METRICS_LISTEN",
        ))
    }

    /// Asks the target, within `timeout`: a gRPC server whether `service` (empty: the server as a
    /// whole) is SERVING, a metrics endpoint whether it answers 200. Its answer, `<url>: SERVING` or
    /// `<url>: OK`; anything else is [`Error::Unhealthy`].
    pub async fn check(&self, service: &str, client: &ClientOptions, timeout: Duration) -> Result<String> {
        let late = |target: &str| Error::Unhealthy {
            target: target.to_owned(),
            problem: format!("no answer within {} s", timeout.as_secs_f64()),
        };
        match self {
            Target::Metrics { addr, path } => {
                let what = format!("http://{addr}{path}");
                tokio::time::timeout(timeout, crate::metrics::http::check(addr, path))
                    .await
                    .map_err(|_| late(&what))??;
                Ok(format!("{what}: OK"))
            }
            Target::Grpc(url) => {
                let peer = client.peer(url).map_err(|problem| bad(format!("URL {url:?}"), problem))?;
                let mut c = HealthClient::new(peer.channel);
                let ask = c.check(HealthCheckRequest { service: service.to_owned() });
                let answer = tokio::time::timeout(timeout, ask)
                    .await
                    .map_err(|_| late(url))?
                    .map_err(|e| Error::Unhealthy { target: url.clone(), problem: e.message().to_owned() })?;
                match ServingStatus::try_from(answer.into_inner().status).unwrap_or(ServingStatus::Unknown) {
                    ServingStatus::Serving => Ok(format!("{url}: SERVING")),
                    other => Err(Error::Unhealthy { target: url.clone(), problem: other.as_str_name().to_owned() }),
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Target;
    use std::collections::HashMap;

    fn env(pairs: &[(&str, &str)]) -> impl Fn(&str) -> Option<String> {
        let m: HashMap<String, String> = pairs.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        move |k| m.get(k).cloned()
    }

    #[test]
    fn urls_name_a_grpc_server_or_a_metrics_endpoint() {
        assert_eq!(Target::parse("http://a:1").unwrap(), Target::Grpc("http://a:1".into()));
        assert_eq!(Target::parse("https://a:1/").unwrap(), Target::Grpc("https://a:1".into()));
        assert_eq!(
            Target::parse("http://a:9464/metrics").unwrap(),
            Target::Metrics { addr: "a:9464".into(), path: "/metrics".into() }
        );
        assert_eq!(Target::parse("127.0.0.1:1").unwrap(), Target::Grpc("http://127.0.0.1:1".into()));
        assert!(Target::parse("ftp://a:1").unwrap_err().to_string().contains("expected host:port"));
        assert!(Target::parse("https://a:1/metrics").is_err());
    }

    #[test]
    fn without_a_url_the_environment_says_what_this_container_serves() {
        let servers = [("GENEPI_METRICS_LISTEN", "0.0.0.0:9464"), ("GENEPI_REPLAY_LISTEN", "0.0.0.0:50051")];
        assert_eq!(Target::from_env(env(&servers)).unwrap(), Target::Grpc("http://127.0.0.1:50051".into()));
        let tls = [("GENEPI_LEARNER_LISTEN", "10.0.0.2:50052"), ("GENEPI_TLS_CERT", "/c.pem")];
        assert_eq!(Target::from_env(env(&tls)).unwrap(), Target::Grpc("https://localhost:50052".into()));
        let actor = [("GENEPI_METRICS_LISTEN", "0.0.0.0:9464")];
        assert_eq!(
            Target::from_env(env(&actor)).unwrap(),
            Target::Metrics { addr: "127.0.0.1:9464".into(), path: "/metrics".into() }
        );
        assert!(Target::from_env(env(&[])).unwrap_err().to_string().contains("nothing to check"));
        let bad = Target::from_env(env(&[("GENEPI_REPLAY_LISTEN", "nope")])).unwrap_err().to_string();
        assert!(bad.contains("GENEPI_REPLAY_LISTEN"), "{bad}");
    }
}
