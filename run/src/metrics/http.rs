//! The metrics endpoint: a minimal HTTP/1.1 server answering `GET /metrics` with a [`Registry`]'s text
//! (and 404 or 405 otherwise), one connection at a time per task, closing after each answer; and
//! [`check`], the client that asks whether such an endpoint answers (`genepi health URL/metrics`).

use super::Registry;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Parses the request head; returns the path of a GET, or the status line to answer with.
fn route(head: &str) -> Result<&str, &'static str> {
    let line = head.lines().next().unwrap_or_default();
    let mut parts = line.split_whitespace();
    match (parts.next(), parts.next()) {
        (Some("GET"), Some(path)) => Ok(path),
        (Some(_), Some(_)) => Err("405 Method Not Allowed"),
        _ => Err("400 Bad Request"),
    }
}

async fn answer(mut stream: TcpStream, registry: Arc<Registry>) -> std::io::Result<()> {
    let mut buf = vec![0u8; 8192];
    let mut n = 0;
    // Read the request head (bodies are not expected); give up on slow or oversized requests.
    let read = async {
        loop {
            let got = stream.read(&mut buf[n..]).await?;
            n += got;
            if got == 0 || buf[..n].windows(4).any(|w| w == b"\r\n\r\n") || n == buf.len() {
                return Ok::<_, std::io::Error>(());
            }
        }
    };
    tokio::time::timeout(Duration::from_secs(5), read)
        .await
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::TimedOut, "request head"))??;
    let head = String::from_utf8_lossy(&buf[..n]);
    let (status, content_type, body) = match route(&head) {
        Ok(path) if path == "/metrics" || path.starts_with("/metrics?") => {
            ("200 OK", "text/plain; version=0.0.4; charset=utf-8", registry.render())
        }
        Ok(_) => ("404 Not Found", "text/plain; charset=utf-8", "metrics are at /metrics\n".to_owned()),
        Err(status) => (status, "text/plain; charset=utf-8", format!("{status}\n")),
    };
    let reply = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {content_type}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
        body.len()
    );
    stream.write_all(reply.as_bytes()).await?;
    stream.shutdown().await
}

/// Serves `registry` over HTTP on `listener` until `shutdown`, sampling the rates once a second.
pub async fn serve(registry: Arc<Registry>, listener: TcpListener, shutdown: impl Future<Output = ()> + Send) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            _ = &mut shutdown => return,
            _ = tick.tick() => registry.tick(),
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    let r = registry.clone();
                    tokio::spawn(async move {
                        if let Err(e) = answer(stream, r).await {
                            tracing::debug!(%peer, error = %e, "metrics request failed");
                        }
                    });
                }
                Err(e) => {
                    tracing::warn!(error = %e, "metrics listener: accept failed");
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            },
        }
    }
}

/// A registry for a role's sources, served in the background (until the runtime ends) on `listen`
/// when given (`--metrics-listen`).
pub async fn start(listen: Option<SocketAddr>) -> crate::Result<Arc<Registry>> {
    let registry = Registry::new();
    if let Some(addr) = listen {
        spawn(registry.clone(), addr, std::future::pending()).await?;
    }
    Ok(registry)
}

/// Binds `addr` and serves `registry` there in the background of the current runtime until
/// `shutdown`; returns the bound address.
pub async fn spawn(
    registry: Arc<Registry>,
    addr: SocketAddr,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> crate::Result<SocketAddr> {
    let what = || format!("binding --metrics-listen {addr}");
    let listener = TcpListener::bind(addr).await.map_err(crate::Error::system(what()))?;
    let bound = listener.local_addr().map_err(crate::Error::system(what()))?;
    tracing::info!(metrics = %format!("http://{bound}/metrics"), "serving metrics");
    tokio::spawn(serve(registry, listener, shutdown));
    Ok(bound)
}

/// Whether `GET path` on `addr` answers HTTP 200 (the status line only is read).
pub async fn check(addr: &str, path: &str) -> crate::Result<()> {
    let what = format!("http://{addr}{path}");
    let io = |e: std::io::Error| crate::Error::System { what: what.clone(), source: e };
    let mut s = TcpStream::connect(addr).await.map_err(io)?;
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").as_bytes()).await.map_err(io)?;
    let mut head = Vec::new();
    let mut buf = [0u8; 256];
    while !head.contains(&b'\n') && head.len() < 4096 {
        let n = s.read(&mut buf).await.map_err(io)?;
        if n == 0 {
            break;
        }
        head.extend_from_slice(&buf[..n]);
    }
    let line = String::from_utf8_lossy(&head);
    let line = line.lines().next().unwrap_or_default();
    let refused = |problem: String| crate::Error::Ended { role: what.clone(), problem };
    match line.split_whitespace().nth(1) {
        Some("200") => Ok(()),
        Some(code) => Err(refused(format!("answered HTTP {code}"))),
        None => Err(refused(format!("no HTTP answer (got {line:?})"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn check_asks_the_endpoint_what_it_serves() {
        let registry = Registry::new();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let addr = spawn(registry, "127.0.0.1:0".parse().unwrap(), async {
            let _ = stopped.await;
        })
        .await
        .unwrap()
        .to_string();
        check(&addr, "/metrics").await.unwrap();
        let e = check(&addr, "/other").await.unwrap_err().to_string();
        assert!(e.contains("answered HTTP 404"), "{e}");
        let _ = stop.send(());
    }

    #[test]
    fn routes() {
        assert_eq!(route("GET /metrics HTTP/1.1\r\n"), Ok("/metrics"));
        assert_eq!(route("POST /metrics HTTP/1.1\r\n"), Err("405 Method Not Allowed"));
        assert_eq!(route(""), Err("400 Bad Request"));
    }
}
