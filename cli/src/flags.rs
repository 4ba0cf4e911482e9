//! Flags shared by several commands: listen addresses and `--metrics-listen`.

/// A listen address: `IP:PORT` or `HOST:PORT` (a host name such as `localhost` is resolved, IPv4
/// first).
pub fn parse_listen(s: &str) -> Result<std::net::SocketAddr, String> {
    if let Ok(a) = s.parse() {
        return Ok(a);
    }
    use std::net::ToSocketAddrs;
    let addrs: Vec<_> = s
        .to_socket_addrs()
        .map_err(|e| format!("{s:?} is not HOST:PORT (e.g. 127.0.0.1:50051 or localhost:50051): {e}"))?
        .collect();
    addrs.iter().find(|a| a.is_ipv4()).or(addrs.first()).copied().ok_or_else(|| format!("{s:?} resolves to no address"))
}

/// `on` or `off`.
pub fn parse_on_off(s: &str) -> Result<bool, String> {
    match s {
        "on" | "true" => Ok(true),
        "off" | "false" => Ok(false),
        _ => Err(format!("{s:?}: expected on or off")),
    }
}

/// The `--envelope on|off` flag of the commands that drive a saved policy.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct EnvelopeArg {
    /// Drive with (`on`) or without (`off`) the safety envelope (docs/DRIVING.md), whatever the policy
    /// was trained with; default: as it was trained.
    #[arg(long, value_name = "on|off", value_parser = parse_on_off)]
    pub envelope: Option<bool>,
}

impl EnvelopeArg {
    /// Applies the flag to `set`.
    pub fn apply(&self, set: &mut genepi_policy::PolicySet) {
        if let Some(on) = self.envelope {
            set.set_envelope(on);
        }
    }
}

/// The `--metrics-listen` flag of every role.
#[derive(clap::Args, Debug, Clone, Default)]
pub struct MetricsArgs {
    /// Serve Prometheus metrics on this address (`GET /metrics`; names in docs/METRICS.md).
    #[arg(long, env = "GENEPI_METRICS_LISTEN", value_parser = parse_listen)]
    pub metrics_listen: Option<std::net::SocketAddr>,
}

impl MetricsArgs {
    /// A registry for the role's sources, served in the background when the flag is given.
    pub async fn start(&self) -> anyhow::Result<std::sync::Arc<genepi_run::metrics::Registry>> {
        Ok(genepi_run::metrics::http::start(self.metrics_listen).await?)
    }
}
