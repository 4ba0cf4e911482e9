//! Access control and transport security shared by every server and client.
//!
//! Credentials are bearer tokens, one per role, or one shared token that stands for every role in
//! small setups. A server that has tokens lets each protected call through only with the token of a
//! role allowed to make it, and tells the handler which role called ([`Caller`]):
//!
//! | call | roles |
//! |---|---|
//! | `Replay.Insert` | actor |
//! | `Replay.Sample`, `Replay.UpdatePriorities` | learner |
//! | `Replay.Checkpoint` | operator |
//! | `Learner.Parameters` | actor, evaluator |
//! | `Learner.ReportEpisodes` | actor, evaluator (evaluation rounds: evaluator only, checked by the learner) |
//!
//! The operator's token, and the shared token, allow every call. No token gets UNAUTHENTICATED, a token
//! of a role not allowed gets PERMISSION_DENIED. `Policy.Act`, `Policy.Describe`, `Replay.Info` and
//! `Learner.Status` stay open unless `all` is set (then any role's token opens them). Health and
//! reflection always stay open, so that orchestrators' probes work. TLS goes through rustls: servers
//! take a certificate and key, clients a CA certificate.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use tonic::body::Body;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Endpoint, Identity, ServerTlsConfig};

/// Who holds a token.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Role {
    /// Drives segments: inserts transitions, follows parameters, reports episodes.
    Actor,
    /// Evaluates: follows parameters, reports evaluation rounds.
    Evaluator,
    /// Trains: samples replay and updates priorities.
    Learner,
    /// Runs the system: every call, checkpoints included.
    Operator,
}

impl Role {
    /// Every role.
    pub const ALL: [Role; 4] = [Role::Actor, Role::Evaluator, Role::Learner, Role::Operator];

    /// Its name in flags and messages.
    pub fn name(self) -> &'static str {
        match self {
            Role::Actor => "actor",
            Role::Evaluator => "evaluator",
            Role::Learner => "learner",
            Role::Operator => "operator",
        }
    }
}

impl std::fmt::Display for Role {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Calls that write or control, and the roles allowed to make them (the operator always is).
pub const PROTECTED_CALLS: &[(&str, &[Role])] = &[
    ("/genepi.v1.Replay/Insert", &[Role::Actor]),
    ("/genepi.v1.Replay/Sample", &[Role::Learner]),
    ("/genepi.v1.Replay/UpdatePriorities", &[Role::Learner]),
    ("/genepi.v1.Replay/Checkpoint", &[]),
    ("/genepi.v1.Learner/Parameters", &[Role::Actor, Role::Evaluator]),
    ("/genepi.v1.Learner/ReportEpisodes", &[Role::Actor, Role::Evaluator]),
];

fn always_open(path: &str) -> bool {
    path.starts_with("/grpc.health.") || path.starts_with("/grpc.reflection.")
}

/// The roles allowed to call `path` (`None`: anyone, no token needed), with `all` closing the open
/// calls to token holders.
pub fn allowed_roles(path: &str, all: bool) -> Option<&'static [Role]> {
    if always_open(path) {
        return None;
    }
    match PROTECTED_CALLS.iter().find(|(p, _)| *p == path) {
        Some((_, roles)) => Some(roles),
        None if all => Some(&Role::ALL),
        None => None,
    }
}

/// Whether a call to `path` needs a token.
pub fn needs_token(path: &str, all: bool) -> bool {
    allowed_roles(path, all).is_some()
}

/// Compares without an early exit, so that timing does not reveal the token.
fn same(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Who made a call, as the server's access rule established it; in every request's extensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Caller {
    /// The server has no tokens: anyone may do anything.
    Open,
    /// The call carried no token (only open calls get through so).
    Anonymous,
    /// The call carried this role's token (the shared token counts as the operator's).
    Role(Role),
}

impl Caller {
    /// Whether this caller may act as `role` (the operator and an open server may act as any).
    pub fn may_act_as(self, role: Role) -> bool {
        match self {
            Caller::Open | Caller::Role(Role::Operator) => true,
            Caller::Role(r) => r == role,
            Caller::Anonymous => false,
        }
    }

    /// The caller of a request (`Open` when no access rule ran, as in-process servers built by tests).
    pub fn of<T>(req: &tonic::Request<T>) -> Self {
        req.extensions().get::<Caller>().copied().unwrap_or(Caller::Open)
    }
}

/// Checks a token: printable ASCII without spaces (what an `authorization` header carries), at least
/// 8 characters.
pub fn check_token(what: &str, token: &str) -> Result<(), String> {
    if token.is_empty() {
        return Err(format!("{what} is empty: give a token or leave the flag out"));
    }
    if let Some(c) = token.chars().find(|c| !c.is_ascii_graphic()) {
        return Err(format!(
            "{what} contains {c:?}: a token must be printable ASCII without spaces, or no client could send it"
        ));
    }
    if token.len() < 8 {
        return Err(format!("{what} is {} characters: use at least 8", token.len()));
    }
    Ok(())
}

/// A server's access rule: the tokens it accepts, by role, and whether every genepi call needs one.
#[derive(Debug, Clone, Default)]
pub struct AuthLayer {
    tokens: Arc<Vec<(Role, String)>>,
    all: bool,
}

impl AuthLayer {
    /// Requires `token` (every role) for the protected calls (every genepi call with `all`).
    pub fn new(token: Option<String>, all: bool) -> Self {
        Self::with_roles(token.filter(|t| !t.is_empty()).map(|t| vec![(Role::Operator, t)]).unwrap_or_default(), all)
    }

    /// Accepts each role's token.
    pub fn with_roles(tokens: Vec<(Role, String)>, all: bool) -> Self {
        Self { tokens: Arc::new(tokens), all }
    }

    fn caller(&self, given: &str) -> Option<Role> {
        // Every comparison runs, so that timing does not tell which role matched.
        let mut found = None;
        for (role, token) in self.tokens.iter() {
            if same(given.as_bytes(), token.as_bytes()) && found.is_none() {
                found = Some(*role);
            }
        }
        found
    }

    /// Decides a call to `path` with `authorization` header value `header`.
    fn decide(&self, path: &str, header: Option<&str>) -> Result<Caller, tonic::Status> {
        if self.tokens.is_empty() {
            return Ok(Caller::Open);
        }
        let given = header.and_then(|v| v.strip_prefix("Bearer "));
        let caller = given.and_then(|g| self.caller(g));
        let Some(roles) = allowed_roles(path, self.all) else {
            return Ok(caller.map_or(Caller::Anonymous, Caller::Role));
        };
        match caller {
            Some(r) if r == Role::Operator || roles.contains(&r) => Ok(Caller::Role(r)),
            Some(r) => {
                let names: Vec<&str> = roles.iter().map(|r| r.name()).chain(["operator"]).collect();
                Err(tonic::Status::permission_denied(format!(
                    "{path} needs the token of role {}; the call carried the {r} role's",
                    names.join(" or ")
                )))
            }
            None => {
                let what = if given.is_some() { "a token the server does not know" } else { "no bearer token" };
                Err(tonic::Status::unauthenticated(format!("{path} needs a token; the call carried {what}")))
            }
        }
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

/// tonic answers a request over the message limit with OUT_OF_RANGE before any handler runs (and no
/// genepi handler answers OUT_OF_RANGE itself: [`is_oversized`]); genepi answers every
/// oversized message with RESOURCE_EXHAUSTED. The code decides, never the message's text.
fn oversize_to_resource_exhausted(resp: &mut http::Response<Body>) {
    let h = resp.headers_mut();
    let code = h.get("grpc-status").and_then(|v| v.to_str().ok()).and_then(|v| v.parse::<i32>().ok());
    if code.is_some_and(|c| is_oversized(tonic::Code::from_i32(c))) {
        h.insert("grpc-status", http::HeaderValue::from_static("8"));
    }
}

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

    fn call(&mut self, mut req: http::Request<Body>) -> Self::Future {
        let header = req.headers().get("authorization").and_then(|v| v.to_str().ok());
        match self.rule.decide(req.uri().path(), header) {
            Ok(caller) => {
                req.extensions_mut().insert(caller);
            }
            Err(status) => return Box::pin(async move { Ok(status.into_http()) }),
        }
        // The clone is the service that was polled ready: swap it in (tower's documented pattern).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            let mut resp = inner.call(req).await?;
            oversize_to_resource_exhausted(&mut resp);
            Ok(resp)
        })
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
        // HTTP/2 pings find a peer that went away without closing its connection (a host that
        // vanished, a network cut) within about 5 s, so calls and streams on it fail instead of
        // hanging until their deadline.
        ep = ep
            .tcp_nodelay(true)
            .connect_timeout(std::time::Duration::from_secs(5))
            .http2_keep_alive_interval(std::time::Duration::from_secs(2))
            .keep_alive_timeout(std::time::Duration::from_secs(3))
            .keep_alive_while_idle(true);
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
    /// A token for every role (small setups).
    pub token: Option<String>,
    /// Each role's own token.
    pub role_tokens: Vec<(Role, String)>,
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
        Ok(b.layer(AuthLayer::with_roles(self.tokens()?, self.token_all)))
    }

    /// Every token the server accepts, checked: the shared one counts as the operator's; two roles
    /// with one token are refused (the server could not tell them apart).
    pub fn tokens(&self) -> Result<Vec<(Role, String)>, String> {
        let mut all = Vec::new();
        if let Some(t) = &self.token {
            check_token("--token", t)?;
            all.push((Role::Operator, t.clone()));
        }
        for (role, t) in &self.role_tokens {
            check_token(&format!("--{role}-token"), t)?;
            if let Some((other, _)) = all.iter().find(|(r, o)| o == t && r != role) {
                return Err(format!("the {role} and {other} tokens are the same: give each role its own"));
            }
            all.push((*role, t.clone()));
        }
        if self.token_all && all.is_empty() {
            return Err("--token-all needs a token (--token or a role's)".into());
        }
        Ok(all)
    }

    /// Whether the server checks tokens.
    pub fn has_tokens(&self) -> bool {
        self.token.as_deref().is_some_and(|t| !t.is_empty()) || !self.role_tokens.is_empty()
    }

    /// Warns when a server listening on `addr`, reachable from other hosts, takes calls without a
    /// token.
    pub fn warn_if_open(&self, addr: std::net::SocketAddr, what: &str) {
        if !addr.ip().is_loopback() && !self.has_tokens() {
            tracing::warn!(
                %addr,
                "{what} listens beyond this host without a token: anyone who reaches {addr} can write to it \
                 (give --token, or a token per role)"
            );
        }
    }
}

/// Whether a status code from tonic's codec says a message was over the size limit: tonic answers an
/// oversized message (decoded or encoded) with OUT_OF_RANGE, a code no genepi service answers with
/// itself.
pub fn is_oversized(code: tonic::Code) -> bool {
    code == tonic::Code::OutOfRange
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

    #[test]
    fn each_role_gets_only_its_calls() {
        let rule = AuthLayer::with_roles(
            vec![
                (Role::Actor, "actor-token".into()),
                (Role::Evaluator, "eval-token".into()),
                (Role::Learner, "learner-token".into()),
                (Role::Operator, "op-token-1".into()),
            ],
            false,
        );
        let call = |path: &str, token: Option<&str>| {
            let h = token.map(|t| format!("Bearer {t}"));
            rule.decide(path, h.as_deref()).map_err(|s| s.code())
        };
        use tonic::Code::{PermissionDenied, Unauthenticated};
        assert_eq!(call("/genepi.v1.Replay/Insert", Some("actor-token")), Ok(Caller::Role(Role::Actor)));
        assert_eq!(call("/genepi.v1.Replay/Insert", Some("learner-token")), Err(PermissionDenied));
        assert_eq!(call("/genepi.v1.Replay/Sample", Some("actor-token")), Err(PermissionDenied));
        assert_eq!(call("/genepi.v1.Replay/Sample", Some("learner-token")), Ok(Caller::Role(Role::Learner)));
        assert_eq!(call("/genepi.v1.Replay/Checkpoint", Some("actor-token")), Err(PermissionDenied));
        assert_eq!(call("/genepi.v1.Replay/Checkpoint", Some("op-token-1")), Ok(Caller::Role(Role::Operator)));
        assert_eq!(call("/genepi.v1.Learner/ReportEpisodes", Some("eval-token")), Ok(Caller::Role(Role::Evaluator)));
        assert_eq!(call("/genepi.v1.Learner/ReportEpisodes", Some("learner-token")), Err(PermissionDenied));
        assert_eq!(call("/genepi.v1.Learner/Parameters", None), Err(Unauthenticated));
        assert_eq!(call("/genepi.v1.Learner/Parameters", Some("wrong-token")), Err(Unauthenticated));
        assert_eq!(call("/genepi.v1.Policy/Act", None), Ok(Caller::Anonymous));
        assert_eq!(call("/genepi.v1.Policy/Act", Some("actor-token")), Ok(Caller::Role(Role::Actor)));
        assert!(Caller::Role(Role::Evaluator).may_act_as(Role::Evaluator));
        assert!(!Caller::Role(Role::Actor).may_act_as(Role::Evaluator));
        assert!(Caller::Open.may_act_as(Role::Evaluator) && Caller::Role(Role::Operator).may_act_as(Role::Actor));
    }

    #[test]
    fn an_oversized_answer_is_known_by_its_code_whatever_the_text() {
        let code = |s: tonic::Status| {
            let mut resp = s.into_http::<Body>();
            oversize_to_resource_exhausted(&mut resp);
            resp.headers().get("grpc-status").and_then(|v| v.to_str().ok()).map(str::to_owned)
        };
        assert_eq!(code(tonic::Status::out_of_range("decoded message length too large")).as_deref(), Some("8"));
        assert_eq!(code(tonic::Status::out_of_range("the limit was passed")).as_deref(), Some("8"));
        assert_eq!(code(tonic::Status::internal("message too large")).as_deref(), Some("13"));
        assert_eq!(code(tonic::Status::invalid_argument("")).as_deref(), Some("3"));
    }

    #[test]
    fn tokens_that_no_client_can_send_are_refused() {
        let opts = |t: &str| ServerOptions { token: Some(t.into()), ..Default::default() };
        assert!(opts("").tokens().unwrap_err().contains("empty"));
        assert!(opts("with\nnewline").tokens().unwrap_err().contains("printable"));
        assert!(opts("has space inside").tokens().is_err());
        assert!(opts("short").tokens().unwrap_err().contains("at least 8"));
        assert_eq!(opts("long-enough").tokens().unwrap().len(), 1);
        let dup = ServerOptions {
            role_tokens: vec![(Role::Actor, "same-token".into()), (Role::Learner, "same-token".into())],
            ..Default::default()
        };
        assert!(dup.tokens().unwrap_err().contains("same"));
        let all_without = ServerOptions { token_all: true, ..Default::default() };
        assert!(all_without.tokens().is_err());
    }
}
