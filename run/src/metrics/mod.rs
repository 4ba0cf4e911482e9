//! Prometheus metrics: every role serves its counters and gauges as Prometheus text (format 0.0.4) on
//! `--metrics-listen`, at `GET /metrics`. The names are listed in `docs/METRICS.md`.
//!
//! A role registers [`Source`]s that read its live counters at each scrape. Counters marked with
//! [`Family::with_rate`] also get a gauge with their per-second rate over the last ~10 s, sampled once a
//! second, so that a plain `curl` shows rates without a Prometheus server.
//!
//! # Layout
//! - this module: [`Family`], [`Source`], [`Registry`] and the text format.
//! - [`http`]: the `GET /metrics` endpoint ([`http::start`], [`http::spawn`], [`http::serve`]).
//! - [`sources`]: the sources of each role.

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Instant;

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

pub mod http;
pub mod sources;

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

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
}
