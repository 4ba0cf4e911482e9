//! Fixtures the test modules share: retrying until a server answers, free ports, rebinding a port,
//! running the binary, an untrained policy file; batches of transitions are [`crate::transitions`] (a file
//! of its own, which the fuzz seeds also use).

use std::future::Future;
use std::time::Duration;

/// The `genepi` binary run with `args`, to its end.
pub fn genepi(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_genepi")).args(args).output().unwrap()
}

/// The stdout of a run that must succeed (else a panic with both streams).
pub fn ok(out: std::process::Output) -> String {
    let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
    assert!(out.status.success(), "{}\n{}", text(&out.stdout), text(&out.stderr));
    String::from_utf8(out.stdout).unwrap()
}

/// An untrained policy of the default profile (monotone actor, envelope) written to `dir`, its path.
pub fn policy_file(dir: &std::path::Path) -> String {
    let cfg = genepi_run::Config::default();
    let mut set =
        genepi_policy::PolicySet::init(&cfg.network, genepi_policy::Sharing::Shared, 1, 7, &candle_core::Device::Cpu)
            .unwrap();
    set.training = Some(cfg.training_info());
    let path = dir.join("policy.safetensors");
    std::fs::write(&path, set.to_bytes().unwrap()).unwrap();
    path.to_str().unwrap().to_owned()
}

/// Calls `attempt` every 20 ms until it gives `Some`, at most `tries` times; panics naming `what`.
pub async fn retry<T, F: Future<Output = Option<T>>>(what: &str, tries: usize, mut attempt: impl FnMut() -> F) -> T {
    for _ in 0..tries {
        if let Some(x) = attempt().await {
            return x;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("{what}: no success in {tries} tries 20 ms apart");
}

/// A port free on loopback now (the OS's pick; another process may take it before the caller does).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Binds `addr` again once its previous listener is gone.
pub async fn bind_retry(addr: std::net::SocketAddr) -> tokio::net::TcpListener {
    retry(&format!("rebinding {addr}"), 100, || async move { tokio::net::TcpListener::bind(addr).await.ok() }).await
}
