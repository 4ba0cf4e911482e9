//! What every genepi gRPC server and client shares: message limits, server reflection, health.

use crate::FILE_DESCRIPTOR_SET;

/// Largest message a genepi server or client sends or accepts (tonic's default is 4 MiB, too small for
/// parameter snapshots of per-agent policy sets and for large transition batches).
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// A status for a failure to read a request stream: tonic's decoder reports a message over the limit
/// as OUT_OF_RANGE, and nothing else it reports has that code (other failures are INTERNAL, CANCELLED,
/// UNAVAILABLE, …); genepi answers every oversized message with RESOURCE_EXHAUSTED, naming the limit.
/// The code decides, never the message's text.
pub fn read_error(status: tonic::Status) -> tonic::Status {
    if crate::access::is_oversized(status.code()) {
        tonic::Status::resource_exhausted(format!(
            "{} (the limit is {MAX_MESSAGE_BYTES} bytes per message)",
            status.message()
        ))
    } else {
        status
    }
}

/// The reflection services, v1 and v1alpha (what Python's grpcio-reflection and older grpcurl speak),
/// advertising `services` (full names such as `genepi.v1.Policy`), the health service and reflection
/// itself: a server lists only what it serves.
#[allow(clippy::type_complexity)]
pub fn reflection(
    services: &[&str],
) -> Result<
    (
        tonic_reflection::server::v1::ServerReflectionServer<impl tonic_reflection::server::v1::ServerReflection>,
        tonic_reflection::server::v1alpha::ServerReflectionServer<
            impl tonic_reflection::server::v1alpha::ServerReflection,
        >,
    ),
    tonic_reflection::server::Error,
> {
    let builder = || {
        let mut b = tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET);
        let always = [
            "grpc.health.v1.Health",
            "grpc.reflection.v1.ServerReflection",
            "grpc.reflection.v1alpha.ServerReflection",
        ];
        for name in services.iter().copied().chain(always) {
            b = b.with_service_name(name);
        }
        b
    };
    Ok((builder().build_v1()?, builder().build_v1alpha()?))
}

pub use tonic_health::server::{HealthReporter, health_reporter};

/// In-process gRPC: a server serves [`InProcessIncoming`] with `serve_with_incoming*`, clients get
/// channels from the matching [`InProcessConnector`]. Each connection is a `tokio::io::duplex` pair;
/// the bytes are real HTTP/2 and protobuf, so in-process and networked runs share one code path.
pub fn in_process() -> (InProcessIncoming, InProcessConnector) {
    let (tx, rx) = tokio::sync::mpsc::channel(64);
    (InProcessIncoming { rx }, InProcessConnector { tx })
}

/// Buffer of one in-process connection, each way.
const DUPLEX_BYTES: usize = 4 << 20;

/// The server side of an in-process transport: a stream of connections.
#[derive(Debug)]
pub struct InProcessIncoming {
    rx: tokio::sync::mpsc::Receiver<tokio::io::DuplexStream>,
}

impl tokio_stream::Stream for InProcessIncoming {
    type Item = Result<tokio::io::DuplexStream, std::io::Error>;

    fn poll_next(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Self::Item>> {
        self.rx.poll_recv(cx).map(|c| c.map(Ok))
    }
}

/// The client side of an in-process transport.
#[derive(Debug, Clone)]
pub struct InProcessConnector {
    tx: tokio::sync::mpsc::Sender<tokio::io::DuplexStream>,
}

impl InProcessConnector {
    /// A lazy channel to the in-process server; it reconnects like a network channel.
    pub fn channel(&self) -> tonic::transport::Channel {
        let tx = self.tx.clone();
        tonic::transport::Endpoint::from_static("http://in-process.invalid").connect_with_connector_lazy(
            tower::service_fn(move |_: tonic::transport::Uri| {
                let tx = tx.clone();
                async move {
                    let (client, server) = tokio::io::duplex(DUPLEX_BYTES);
                    tx.send(server).await.map_err(|_| {
                        std::io::Error::new(std::io::ErrorKind::ConnectionRefused, "the in-process server is gone")
                    })?;
                    Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(client))
                }
            }),
        )
    }
}

/// Connection streams any genepi server accepts: TCP or in-process.
pub enum Incoming {
    /// A bound TCP listener.
    Tcp(tokio::net::TcpListener),
    /// An in-process transport.
    InProcess(InProcessIncoming),
}

impl From<tokio::net::TcpListener> for Incoming {
    fn from(l: tokio::net::TcpListener) -> Self {
        Incoming::Tcp(l)
    }
}

impl From<InProcessIncoming> for Incoming {
    fn from(i: InProcessIncoming) -> Self {
        Incoming::InProcess(i)
    }
}

/// Serves `router` on `incoming` until `shutdown` resolves.
pub async fn serve_router(
    router: tonic::transport::server::Router<
        tower::layer::util::Stack<crate::access::AuthLayer, tower::layer::util::Identity>,
    >,
    incoming: Incoming,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), tonic::transport::Error> {
    match incoming {
        Incoming::Tcp(l) => {
            use tokio_stream::StreamExt;
            // Small answers must leave at once: without TCP_NODELAY, Nagle's algorithm holds a response's
            // last segment until the client's delayed ACK (about 40 ms on Linux).
            let streams = tokio_stream::wrappers::TcpListenerStream::new(l).map(|s| {
                s.inspect(|s| {
                    if let Err(e) = s.set_nodelay(true) {
                        tracing::debug!("TCP_NODELAY not set: {e}");
                    }
                })
            });
            router.serve_with_incoming_shutdown(streams, shutdown).await
        }
        Incoming::InProcess(i) => router.serve_with_incoming_shutdown(i, shutdown).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_oversized_read_is_known_by_its_code_whatever_the_text() {
        for text in ["Error, decoded message length too large: found 9 bytes, the limit is: 4 bytes", "", "anything"] {
            let s = read_error(tonic::Status::out_of_range(text));
            assert_eq!(s.code(), tonic::Code::ResourceExhausted, "{text:?}");
            assert!(s.message().starts_with(text) && s.message().contains("limit"), "{}", s.message());
        }
        // Another failure stays what it is, even when its text speaks of size.
        let s = read_error(tonic::Status::internal("message too large"));
        assert_eq!((s.code(), s.message()), (tonic::Code::Internal, "message too large"));
    }
}
