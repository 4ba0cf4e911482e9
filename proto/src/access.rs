//! Access control and transport security shared by every server and client.
//!
//! With a token, every call that writes or controls — `Replay.Insert`, `Replay.Sample` (it advances
//! the rate limiter), `Replay.UpdatePriorities`, `Replay.Checkpoint`, `Learner.Parameters`,
//! `Learner.ReportEpisodes` — needs `authorization: Bearer <token>` and gets UNAUTHENTICATED without
//! it. `Policy.Act`, `Policy.Describe`, `Replay.Info` and `Learner.Status` stay open unless `all` is
//! set. Health and reflection always stay open, so that orchestrators' probes work.
//! TLS goes through rustls: servers take a certificate and key, clients a CA certificate.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use tonic::body::Body;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};

/// Calls that write or control, protected by a token.
pub const PROTECTED_CALLS: &[&str] = &[
    "/genepi.v1.Replay/Insert",
    "/genepi.v1.Replay/Sample",
    "/genepi.v1.Replay/UpdatePriorities",
    "/genepi.v1.Replay/Checkpoint",
    "/genepi.v1.Learner/Parameters",
    "/genepi.v1.Learner/ReportEpisodes",
];

fn always_open(path: &str) -> bool {
    path.starts_with("/grpc.health.") || path.starts_with("/grpc.reflection.")
}

/// Whether a call to `path` needs the token.
pub fn needs_token(path: &str, all: bool) -> bool {
    !always_open(path) && (all || PROTECTED_CALLS.contains(&path))
}

/// Compares without an early exit, so that timing does not reveal the token.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// A server's access rule: no token (everything open), or a token for writes (or for everything).
#[derive(Debug, Clone, Default)]
pub struct AuthLayer {
    token: Option<Arc<str>>,
    all: bool,
}

impl AuthLayer {
    /// Requires `token` for the protected calls (every genepi call with `all`).
    pub fn new(token: Option<String>, all: bool) -> Self {
        Self { token: token.filter(|t| !t.is_empty()).map(Into::into), all }
    }
}

impl<S> tower::Layer<S> for AuthLayer {
    type Service = Auth<S>;

    fn layer(&self, inner: S) -> Auth<S> {
        Auth { inner, rule: self.clone() }
    }
}

/// The service [`AuthLayer`] wraps around a server's routes.
#[derive(Debug, Clone)]
pub struct Auth<S> {
    inner: S,
    rule: AuthLayer,
}

type BoxFuture<T> = Pin<Box<dyn Future<Output = T> + Send>>;

impl<S> tower::Service<http::Request<Body>> for Auth<S>
where
    S: tower::Service<http::Request<Body>, Response = http::Response<Body>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    S::Error: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = BoxFuture<Result<Self::Response, Self::Error>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<Body>) -> Self::Future {
        if let Some(token) = &self.rule.token
            && needs_token(req.uri().path(), self.rule.all)
        {
            let given = req
                .headers()
                .get("authorization")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.strip_prefix("Bearer "));
            if !given.is_some_and(|g| same(g.as_bytes(), token.as_bytes())) {
                let what = if given.is_some() { "a wrong bearer token" } else { "no bearer token" };
                let status = tonic::Status::unauthenticated(format!(
                    "{} needs the server's token; the call carried {what}",
                    req.uri().path()
                ));
                return Box::pin(async move { Ok(status.into_http()) });
            }
        }
        // The clone is the service that was polled ready: swap it in (tower's documented pattern).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(inner.call(req))
    }
}

/// Adds `authorization: Bearer <token>` to every call when a token is set.
#[derive(Debug, Clone, Default)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl BearerToken {
    /// A token interceptor; `None` adds nothing. A token with characters a header cannot carry is an
    /// error.
    pub fn new(token: Option<&str>) -> Result<Self, String> {
        match token.filter(|t| !t.is_empty()) {
            None => Ok(Self(None)),
            Some(t) => format!("Bearer {t}")
                .parse()
                .map(|v| Self(Some(v)))
                .map_err(|_| "the token must be printable ASCII".into()),
        }
    }
}

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(v) = &self.0 {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

/// A channel that carries the token.
pub type AuthChannel = InterceptedService<Channel, BearerToken>;

/// What a client needs to reach a server: the channel and the token to present.
#[derive(Debug, Clone)]
pub struct Peer {
    /// The transport.
    pub channel: Channel,
    /// The token interceptor.
    pub token: BearerToken,
}

impl Peer {
    /// A peer without a token.
    pub fn open(channel: Channel) -> Self {
        Self { channel, token: BearerToken::default() }
    }

    /// The channel with the token attached.
    pub fn auth_channel(&self) -> AuthChannel {
        InterceptedService::new(self.channel.clone(), self.token.clone())
    }
}

/// How a client connects: token and TLS.
#[derive(Debug, Clone, Default)]
pub struct ClientOptions {
    /// Bearer token for protected calls.
    pub token: Option<String>,
    /// CA certificate (PEM) to verify `https://` servers with.
    pub tls_ca: Option<PathBuf>,
}

fn read(path: &Path, what: &str) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{what} {}: {e}", path.display()))
}

impl ClientOptions {
    /// A lazy peer at `url` (`http://` or, with a CA, `https://`).
    pub fn peer(&self, url: &str) -> Result<Peer, String> {
        let mut ep = Endpoint::from_shared(url.to_owned()).map_err(|e| format!("bad address {url:?}: {e}"))?;
        ep = ep.tcp_nodelay(true).connect_timeout(std::time::Duration::from_secs(5));
        if let Some(ca) = &self.tls_ca {
            let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca, "TLS CA certificate")?));
            ep = ep.tls_config(tls).map_err(|e| format!("TLS for {url}: {e}"))?;
        } else if url.starts_with("https://") {
            return Err(format!("{url} is https: give the CA certificate (--tls-ca)"));
        }
        Ok(Peer { channel: ep.connect_lazy(), token: BearerToken::new(self.token.as_deref())? })
    }
}

/// How a server accepts: token rule and TLS.
#[derive(Debug, Clone, Default)]
pub struct ServerOptions {
    /// Token for protected calls.
    pub token: Option<String>,
    /// Require the token on every genepi call.
    pub token_all: bool,
    /// Certificate (PEM) to serve TLS with.
    pub tls_cert: Option<PathBuf>,
    /// Its private key (PEM).
    pub tls_key: Option<PathBuf>,
}

/// A tonic server with the options applied.
pub type Server = tonic::transport::Server<tower::layer::util::Stack<AuthLayer, tower::layer::util::Identity>>;

impl ServerOptions {
    /// A server builder with TLS (when configured) and the token rule.
    pub fn builder(&self) -> Result<Server, String> {
        let mut b = tonic::transport::Server::builder();
        match (&self.tls_cert, &self.tls_key) {
            (Some(c), Some(k)) => {
                let id = Identity::from_pem(read(c, "TLS certificate")?, read(k, "TLS key")?);
                b = b.tls_config(ServerTlsConfig::new().identity(id)).map_err(|e| format!("TLS: {e}"))?;
            }
            (None, None) => {}
            _ => return Err("--tls-cert and --tls-key go together".into()),
        }
        Ok(b.layer(AuthLayer::new(self.token.clone(), self.token_all)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn which_calls_need_the_token() {
        assert!(needs_token("/genepi.v1.Replay/Insert", false));
        assert!(needs_token("/genepi.v1.Learner/Parameters", false));
        assert!(!needs_token("/genepi.v1.Policy/Act", false));
        assert!(needs_token("/genepi.v1.Policy/Act", true));
        assert!(!needs_token("/grpc.health.v1.Health/Check", true));
        assert!(same(b"abc", b"abc") && !same(b"abc", b"abd") && !same(b"abc", b"ab"));
        assert!(BearerToken::new(Some("bad\ntoken")).is_err());
    }
}
