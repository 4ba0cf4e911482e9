//! Prometheus metrics: every role serves its counters and gauges as Prometheus text (format 0.0.4) on
//! `--metrics-listen`, at `GET /metrics`. The names are listed in `docs/METRICS.md`.
//!
//! A role registers [`Source`]s that read its live counters at each scrape. Counters marked with
//! [`Family::with_rate`] also get a gauge with their per-second rate over the last ~10 s, sampled once a
//! second, so that a plain `curl` shows rates without a Prometheus server.

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};

/// Prometheus metric type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Only ever increases.
    Counter,
    /// Goes up and down.
    Gauge,
}

/// One metric: its name, help, type and labelled values.
#[derive(Debug, Clone)]
pub struct Family {
    name: &'static str,
    help: &'static str,
    kind: Kind,
    rate: Option<(&'static str, &'static str)>,
    samples: Vec<(Vec<(&'static str, String)>, f64)>,
}

impl Family {
    /// A counter.
    pub fn counter(name: &'static str, help: &'static str) -> Self {
        Self { name, help, kind: Kind::Counter, rate: None, samples: Vec::new() }
    }

    /// A gauge.
    pub fn gauge(name: &'static str, help: &'static str) -> Self {
        Self { name, help, kind: Kind::Gauge, rate: None, samples: Vec::new() }
    }

    /// Also exports the counter's per-second rate as the gauge `name`.
    pub fn with_rate(mut self, name: &'static str, help: &'static str) -> Self {
        self.rate = Some((name, help));
        self
    }

    /// Adds an unlabelled value.
    pub fn value(mut self, v: f64) -> Self {
        self.samples.push((Vec::new(), v));
        self
    }

    /// Adds a value with labels.
    pub fn labelled(&mut self, labels: Vec<(&'static str, String)>, v: f64) {
        self.samples.push((labels, v));
    }
}

/// Something that reads a role's metrics at each scrape.
pub trait Source: Send + Sync + 'static {
    /// The current values.
    fn collect(&self) -> Vec<Family>;
}

impl<F: Fn() -> Vec<Family> + Send + Sync + 'static> Source for F {
    fn collect(&self) -> Vec<Family> {
        self()
    }
}

fn escape_label(v: &str) -> String {
    v.replace('\\', "\\\\").replace('"', "\\\"").replace('\n', "\\n")
}

fn series_key(name: &str, labels: &[(&'static str, String)]) -> String {
    let mut k = name.to_owned();
    if !labels.is_empty() {
        k.push('{');
        for (i, (l, v)) in labels.iter().enumerate() {
            if i > 0 {
                k.push(',');
            }
            let _ = write!(k, "{l}=\"{}\"", escape_label(v));
        }
        k.push('}');
    }
    k
}

fn number(v: f64) -> String {
    if v.is_nan() {
        "NaN".into()
    } else if v.is_infinite() {
        if v > 0.0 { "+Inf".into() } else { "-Inf".into() }
    } else {
        format!("{v}")
    }
}

/// A window of counter readings, one a second, for the rate gauges.
#[derive(Debug, Default)]
struct History {
    readings: VecDeque<(Instant, BTreeMap<String, f64>)>,
}

const WINDOW: usize = 10;

/// The metrics of one process: its sources and the rate history.
#[derive(Default)]
pub struct Registry {
    sources: Mutex<Vec<Arc<dyn Source>>>,
    history: Mutex<History>,
}

impl std::fmt::Debug for Registry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Registry").finish_non_exhaustive()
    }
}

impl Registry {
    /// An empty registry.
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    /// Adds a source.
    pub fn register(&self, s: impl Source) {
        self.sources.lock().unwrap_or_else(PoisonError::into_inner).push(Arc::new(s));
    }

    fn collect(&self) -> Vec<Family> {
        let sources = self.sources.lock().unwrap_or_else(PoisonError::into_inner).clone();
        sources.iter().flat_map(|s| s.collect()).collect()
    }

    fn rated(families: &[Family]) -> BTreeMap<String, f64> {
        families
            .iter()
            .filter(|f| f.rate.is_some())
            .flat_map(|f| f.samples.iter().map(move |(l, v)| (series_key(f.name, l), *v)))
            .collect()
    }

    /// Records one reading of the rated counters (called once a second).
    pub fn tick(&self) {
        let now = Instant::now();
        let reading = Self::rated(&self.collect());
        let mut h = self.history.lock().unwrap_or_else(PoisonError::into_inner);
        h.readings.push_back((now, reading));
        while h.readings.len() > WINDOW + 1 {
            h.readings.pop_front();
        }
    }

    /// The Prometheus text of every metric.
    pub fn render(&self) -> String {
        let families = self.collect();
        let now = Instant::now();
        let oldest = self.history.lock().unwrap_or_else(PoisonError::into_inner).readings.front().cloned();
        let mut out = String::new();
        for f in &families {
            let kind = match f.kind {
                Kind::Counter => "counter",
                Kind::Gauge => "gauge",
            };
            let _ = writeln!(out, "# HELP {} {}\n# TYPE {} {kind}", f.name, f.help, f.name);
            for (labels, v) in &f.samples {
                let _ = writeln!(out, "{} {}", series_key(f.name, labels), number(*v));
            }
            if let Some((rate_name, rate_help)) = f.rate {
                let _ = writeln!(out, "# HELP {rate_name} {rate_help}\n# TYPE {rate_name} gauge");
                for (labels, v) in &f.samples {
                    let rate = oldest.as_ref().and_then(|(t, r)| {
                        let dt = now.duration_since(*t).as_secs_f64();
                        let before = r.get(&series_key(f.name, labels))?;
                        (dt >= 0.5).then(|| ((v - before) / dt).max(0.0))
                    });
                    let _ = writeln!(out, "{} {}", series_key(rate_name, labels), number(rate.unwrap_or(0.0)));
                }
            }
        }
        out
    }
}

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

/// The sources of each role; every name here is listed in `docs/METRICS.md`.
pub mod sources {
    use super::{Family, Registry};
    use genepi_actor::role::unix_ms;
    use genepi_actor::stats::ActorStats;
    use genepi_learner::service::LearnerShared;
    use genepi_qualify::role::EvaluatorStats;
    use genepi_replay::TableSet;
    use std::sync::Arc;
    use std::sync::atomic::Ordering::Relaxed;

    /// A replay shard's tables.
    pub fn replay(registry: &Registry, shard: &str, tables: Arc<TableSet>) {
        let shard = shard.to_owned();
        registry.register(move || {
            let mut f = [
                Family::gauge("genepi_replay_size", "Items held, per table."),
                Family::gauge("genepi_replay_capacity", "Items a table holds at most."),
                Family::counter("genepi_replay_inserted_total", "Items inserted, per table.")
                    .with_rate("genepi_replay_inserts_per_second", "Items inserted per second (last ~10 s)."),
                Family::counter("genepi_replay_sampled_total", "Items sampled, per table.")
                    .with_rate("genepi_replay_samples_per_second", "Items sampled per second (last ~10 s)."),
                Family::counter("genepi_replay_removed_total", "Items removed by capacity or max_times_sampled."),
                Family::counter("genepi_replay_rejected_batches_total", "Inserted batches refused as bad input."),
                Family::counter("genepi_replay_limiter_insert_waits_total", "Insert calls the rate limiter held."),
                Family::counter("genepi_replay_limiter_sample_waits_total", "Sample calls the rate limiter held."),
                Family::counter(
                    "genepi_replay_duplicates_total",
                    "Rows a writer sent again that the table already held (skipped, not stored twice).",
                ),
                Family::gauge(
                    "genepi_replay_crash_restores",
                    "Restores from a checkpoint that was not the table's final one (the shard was killed).",
                ),
            ];
            for t in tables.iter() {
                let i = t.info();
                let l = || vec![("shard", shard.clone()), ("table", t.name().to_owned())];
                let values = [
                    i.size as f64,
                    i.config.capacity as f64,
                    i.inserted as f64,
                    i.sampled as f64,
                    i.removed as f64,
                    i.rejected_batches as f64,
                    i.limiter.insert_waits as f64,
                    i.limiter.sample_waits as f64,
                    i.duplicates as f64,
                    f64::from(i.crash_restores),
                ];
                for (fam, v) in f.iter_mut().zip(values) {
                    fam.labelled(l(), v);
                }
            }
            f.into()
        });
    }

    /// The learner: steps, losses, versions, reports and the latest evaluation.
    pub fn learner(registry: &Registry, shared: Arc<LearnerShared>) {
        registry.register(move || {
            let s = &shared;
            let version = s.params.version();
            let summary = s.record.summary();
            let mut out = vec![
                Family::counter("genepi_learner_steps_total", "Learner steps (gradient updates).")
                    .with_rate("genepi_learner_steps_per_second", "Learner steps per second (last ~10 s).")
                    .value(s.counters.steps.load(Relaxed) as f64),
                Family::gauge("genepi_learner_policy_version", "Latest published policy version.")
                    .value(version as f64),
                Family::counter("genepi_learner_decisions_total", "Agent decisions reported by actors.")
                    .with_rate(
                        "genepi_learner_decisions_per_second",
                        "Reported agent decisions per second (last ~10 s).",
                    )
                    .value(s.counters.decisions.load(Relaxed) as f64),
                Family::counter("genepi_learner_episodes_total", "Training episodes reported by actors.")
                    .value(s.counters.episodes.load(Relaxed) as f64),
                Family::counter(
                    "genepi_learner_sample_wait_seconds_total",
                    "Seconds the learner thread waited for sampled batches (replay filling or rate limiter).",
                )
                .value(s.counters.sample_wait_us.load(Relaxed) as f64 / 1e6),
                Family::gauge("genepi_learner_uptime_seconds", "Seconds since the learner started.")
                    .value(s.counters.elapsed_s()),
                Family::counter("genepi_learner_evaluation_rounds_total", "Evaluation rounds received.")
                    .value(summary.rounds as f64),
                Family::gauge("genepi_learner_converged", "1 once an evaluation round passed the bar (docs/ROAD.md).")
                    .value(f64::from(u8::from(summary.converged))),
                Family::gauge("genepi_learner_discriminated", "1 once the policy discriminated motivations.")
                    .value(f64::from(u8::from(summary.time_to_discrimination_s.is_some()))),
            ];
            if let Some([critic, actor, q]) = s.counters.last_losses() {
                out.push(
                    Family::gauge("genepi_learner_critic_loss", "Mean critic loss, last metrics window.").value(critic),
                );
                out.push(
                    Family::gauge("genepi_learner_actor_loss", "Mean actor loss, last metrics window.").value(actor),
                );
                out.push(
                    Family::gauge("genepi_learner_q_mean", "Mean Q of the policy's actions, last window.").value(q),
                );
            }
            if let Some(ev) = s.record.latest_evaluation() {
                out.push(
                    Family::gauge("genepi_eval_mean_score", "Mean agent score, latest round.")
                        .value(ev.mean_score.into()),
                );
                out.push(
                    Family::gauge("genepi_eval_worst_score", "Worst agent score, latest round.")
                        .value(ev.worst_score.into()),
                );
                out.push(
                    Family::gauge("genepi_eval_collisions", "Collisions, latest round.").value(ev.collisions.into()),
                );
                out.push(
                    Family::gauge("genepi_eval_policy_version", "Policy version of the latest round.")
                        .value(ev.policy_version as f64),
                );
            }
            let mut lag = Family::gauge(
                "genepi_learner_source_version_lag",
                "Published version minus the version a reporting actor or evaluator drives with.",
            );
            for (source, v) in s.record.source_versions() {
                lag.labelled(vec![("source", source)], version.saturating_sub(v) as f64);
            }
            out.push(lag);
            out
        });
    }

    /// An actor.
    pub fn actor(registry: &Registry, id: &str, stats: Arc<ActorStats>) {
        let id = id.to_owned();
        registry.register(move || {
            let s = &stats;
            let parameters_at = s.parameters_unix_ms.load(Relaxed);
            let mut out = vec![
                Family::counter("genepi_actor_decisions_total", "Agent decisions made.")
                    .with_rate("genepi_actor_decisions_per_second", "Agent decisions per second (last ~10 s).")
                    .value(s.decisions.load(Relaxed) as f64),
                Family::counter("genepi_actor_episodes_total", "Training episodes finished.")
                    .value(s.episodes.load(Relaxed) as f64),
                Family::counter("genepi_actor_transitions_sent_total", "Transitions stored in replay.")
                    .value(s.transitions_sent.load(Relaxed) as f64),
                Family::counter(
                    "genepi_actor_transitions_dropped_total",
                    "Transitions dropped (replay away, or refused).",
                )
                .value(s.transitions_dropped.load(Relaxed) as f64),
                Family::counter("genepi_actor_transitions_generated_total", "Transitions made (put into the outbox).")
                    .value(s.account.generated.load(Relaxed) as f64),
                {
                    let a = &s.account;
                    let mut f = Family::counter(
                        "genepi_actor_transitions_dropped_by_reason_total",
                        "Transitions dropped or cut, by reason (outbox: the bound while no shard takes batches; \
                         refused; shutdown: queued when stopped; cut: in a call cut when stopped).",
                    );
                    for (reason, c) in [
                        ("outbox", &a.dropped_outbox),
                        ("refused", &a.dropped_refused),
                        ("shutdown", &a.dropped_shutdown),
                        ("cut", &a.cut_at_shutdown),
                    ] {
                        f.labelled(vec![("reason", reason.to_owned())], c.load(Relaxed) as f64);
                    }
                    f
                },
                Family::counter("genepi_actor_reports_dropped_total", "Episode reports dropped (learner away).")
                    .value(s.reports_dropped.load(Relaxed) as f64),
                Family::gauge("genepi_actor_pending_batches", "Transition batches waiting for replay.")
                    .value(s.pending_batches.load(Relaxed) as f64),
                Family::gauge("genepi_actor_policy_version", "Policy version it drives with.")
                    .value(s.policy_version.load(Relaxed) as f64),
            ];
            if parameters_at > 0 {
                let age = unix_ms().saturating_sub(parameters_at) as f64 / 1e3;
                out.push(
                    Family::gauge("genepi_actor_parameters_age_seconds", "Seconds since it last got newer parameters.")
                        .value(age),
                );
            }
            for f in &mut out {
                for (labels, _) in &mut f.samples {
                    labels.push(("actor", id.clone()));
                }
            }
            out
        });
    }

    /// The policy service.
    pub fn policy(registry: &Registry, stats: Arc<genepi_policy::service::PolicyStats>) {
        registry.register(move || {
            vec![
                Family::counter("genepi_policy_act_requests_total", "Act calls.")
                    .with_rate("genepi_policy_act_requests_per_second", "Act calls per second (last ~10 s).")
                    .value(stats.requests.load(Relaxed) as f64),
                Family::counter("genepi_policy_drivers_total", "Drivers answered by Act.")
                    .with_rate("genepi_policy_actions_per_second", "Drivers answered per second (last ~10 s).")
                    .value(stats.drivers.load(Relaxed) as f64),
                Family::counter("genepi_policy_act_refused_total", "Act calls refused as bad input.")
                    .value(stats.refused.load(Relaxed) as f64),
            ]
        });
    }

    /// The evaluator.
    pub fn evaluator(registry: &Registry, stats: Arc<EvaluatorStats>) {
        registry.register(move || {
            let s = &stats;
            let score = |a: &std::sync::atomic::AtomicU32| f64::from(f32::from_bits(a.load(Relaxed)));
            let mut out = vec![
                Family::counter("genepi_evaluator_rounds_total", "Evaluation rounds finished.")
                    .value(s.rounds.load(Relaxed) as f64),
                Family::counter("genepi_evaluator_passed_rounds_total", "Rounds that passed the convergence bar.")
                    .value(s.passed_rounds.load(Relaxed) as f64),
                Family::counter(
                    "genepi_evaluator_reports_failed_total",
                    "Rounds whose report did not reach the learner.",
                )
                .value(s.reports_failed.load(Relaxed) as f64),
            ];
            if s.rounds.load(Relaxed) > 0 {
                out.push(
                    Family::gauge("genepi_evaluator_mean_score", "Mean agent score, last round.")
                        .value(score(&s.mean_score)),
                );
                out.push(
                    Family::gauge("genepi_evaluator_worst_score", "Worst agent score, last round.")
                        .value(score(&s.worst_score)),
                );
                out.push(
                    Family::gauge("genepi_evaluator_collisions", "Collisions, last round.")
                        .value(s.collisions.load(Relaxed) as f64),
                );
                out.push(
                    Family::gauge("genepi_evaluator_policy_version", "Policy version of the last round.")
                        .value(s.policy_version.load(Relaxed) as f64),
                );
            }
            out
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn renders_prometheus_text_with_rates() {
        let r = Registry::new();
        let n = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let m = n.clone();
        r.register(move || {
            let mut f = Family::counter("x_total", "Things.").with_rate("x_per_second", "Things per second.");
            f.labelled(vec![("table", "a\"b".into())], m.load(std::sync::atomic::Ordering::Relaxed) as f64);
            vec![f, Family::gauge("y", "A gauge.").value(f64::NAN)]
        });
        r.tick();
        n.store(10, std::sync::atomic::Ordering::Relaxed);
        // Pretend the first reading is a second old.
        r.history.lock().unwrap().readings[0].0 -= Duration::from_secs(1);
        let text = r.render();
        assert!(text.contains("# TYPE x_total counter\nx_total{table=\"a\\\"b\"} 10\n"), "{text}");
        assert!(text.contains("# TYPE y gauge\ny NaN\n"), "{text}");
        let rate: f64 =
            text.lines().find_map(|l| l.strip_prefix("x_per_second{table=\"a\\\"b\"} ")).unwrap().parse().unwrap();
        assert!((9.0..=10.0).contains(&rate), "{rate}");
    }

    #[test]
    fn routes() {
        assert_eq!(route("GET /metrics HTTP/1.1\r\n"), Ok("/metrics"));
        assert_eq!(route("POST /metrics HTTP/1.1\r\n"), Err("405 Method Not Allowed"));
        assert_eq!(route(""), Err("400 Bad Request"));
    }
}
