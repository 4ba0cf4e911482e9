//! Every role as its own `genepi` process on loopback, each with `--metrics-listen`: each endpoint
//! serves the names `docs/METRICS.md` lists for its role, and the counters move during a short run.
//! The actor logs JSON lines that carry its role and id.

use crate::common::free_port;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Children killed when the test ends, however it ends.
struct Processes(Vec<Child>);

impl Drop for Processes {
    fn drop(&mut self) {
        for c in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn(processes: &mut Processes, args: &[String], stderr: Option<std::fs::File>) {
    let child = Command::new(env!("CARGO_BIN_EXE_genepi"))
        .args(args)
        .env("GENEPI_LOG", "info")
        .stdout(Stdio::null())
        .stderr(stderr.map_or_else(Stdio::null, Stdio::from))
        .spawn()
        .expect("genepi starts");
    processes.0.push(child);
}

/// `GET /metrics`: the samples by series (`name{labels}`), and the declared metric names.
fn scrape(port: u16) -> Option<(BTreeMap<String, f64>, Vec<String>)> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: test\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    assert!(head.contains("text/plain; version=0.0.4"), "{head}");
    let mut samples = BTreeMap::new();
    let mut names = Vec::new();
    for line in body.lines() {
        if let Some(t) = line.strip_prefix("# TYPE ") {
            names.push(t.split_whitespace().next().unwrap().to_owned());
        } else if !line.starts_with('#') && !line.is_empty() {
            let (series, value) = line.rsplit_once(' ').unwrap();
            samples.insert(series.to_owned(), value.parse().unwrap());
        }
    }
    Some((samples, names))
}

/// The sum of a metric over its label sets.
fn total(samples: &BTreeMap<String, f64>, name: &str) -> f64 {
    samples.iter().filter(|(k, _)| k.split('{').next() == Some(name)).map(|(_, v)| v).sum()
}

/// The metric names of each section of docs/METRICS.md, rate gauges included.
fn documented() -> BTreeMap<String, Vec<String>> {
    let doc = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/METRICS.md")).unwrap();
    let mut sections: BTreeMap<String, Vec<String>> = BTreeMap::new();
    let mut current = String::new();
    for line in doc.lines() {
        if let Some(h) = line.strip_prefix("## ") {
            current = h.split_whitespace().next().unwrap().to_lowercase();
        } else if line.starts_with("| `genepi_") {
            let names = line.split('`').skip(1).step_by(2).filter(|n| n.starts_with("genepi_"));
            sections.entry(current.clone()).or_default().extend(names.map(str::to_owned));
        }
    }
    sections
}

#[test]
fn every_role_serves_its_documented_metrics_and_the_counters_move() {
    let dir = tempfile::tempdir().unwrap();
    let s = |x: &str| x.to_owned();
    let (replay, learner) = (free_port(), free_port());
    let (m_replay, m_learner, m_actor, m_eval) = (free_port(), free_port(), free_port(), free_port());
    let replay_url = format!("http://127.0.0.1:{replay}");
    let learner_url = format!("http://127.0.0.1:{learner}");
    let mut p = Processes(Vec::new());
    let metrics = |port: u16| vec![s("--metrics-listen"), format!("127.0.0.1:{port}")];
    let replay_args = [
        vec![s("replay"), s("--listen"), format!("127.0.0.1:{replay}"), s("--id"), s("replay-{hostname}")],
        vec![s("--min-size"), s("200"), s("--samples-per-insert"), s("0")],
        metrics(m_replay),
    ];
    spawn(&mut p, &replay_args.concat(), None);
    let learner_args = [
        vec![s("learner"), s("--listen"), format!("127.0.0.1:{learner}"), s("--replay"), replay_url.clone()],
        vec![s("--agents"), s("4"), s("--no-stop"), s("--max-minutes"), s("2"), s("--quiet")],
        vec![s("--out"), dir.path().join("run").display().to_string()],
        metrics(m_learner),
    ];
    spawn(&mut p, &learner_args.concat(), None);
    let actor_log = dir.path().join("actor.log");
    let actor_args = [
        vec![s("--log-format"), s("json"), s("actor"), s("--learner"), learner_url.clone()],
        vec![s("--replay"), replay_url, s("--agents"), s("4"), s("--id"), s("actor-{hostname}")],
        metrics(m_actor),
    ];
    spawn(&mut p, &actor_args.concat(), Some(std::fs::File::create(&actor_log).unwrap()));
    let eval_args = [
        vec![s("evaluator"), s("--learner"), learner_url, s("--agents"), s("4"), s("--eval-every-s"), s("1")],
        metrics(m_eval),
    ];
    spawn(&mut p, &eval_args.concat(), None);

    let endpoints = [("replay", m_replay), ("learner", m_learner), ("actor", m_actor), ("evaluator", m_eval)];
    let moving = [
        ("replay", "genepi_replay_inserted_total"),
        ("replay", "genepi_replay_sampled_total"),
        ("learner", "genepi_learner_steps_total"),
        ("learner", "genepi_learner_decisions_total"),
        ("actor", "genepi_actor_decisions_total"),
        ("actor", "genepi_actor_transitions_sent_total"),
        ("evaluator", "genepi_evaluator_rounds_total"),
    ];
    let docs = documented();
    let deadline = Instant::now() + Duration::from_secs(240);
    let mut first: BTreeMap<&str, BTreeMap<String, f64>> = BTreeMap::new();
    loop {
        assert!(Instant::now() < deadline, "the counters did not all move in time; first scrapes: {first:?}");
        std::thread::sleep(Duration::from_millis(500));
        let now: BTreeMap<&str, _> = endpoints.iter().filter_map(|(r, port)| Some((*r, scrape(*port)?))).collect();
        if now.len() < endpoints.len() {
            continue;
        }
        // Every documented name is declared once the role has had time to fill its conditional gauges.
        let complete = endpoints.iter().all(|(role, _)| {
            let names = &now[role].1;
            let wanted: Vec<_> = match *role {
                "learner" => [&docs["learner"][..], &docs["policy"][..]].concat(),
                r => docs[r].clone(),
            };
            wanted.iter().all(|n| names.contains(n))
        });
        if !complete {
            continue;
        }
        let Some(before) = (!first.is_empty()).then_some(&first) else {
            // Start counting from the first complete scrape with some activity on every endpoint.
            if moving.iter().all(|(r, n)| total(&now[r].0, n) > 0.0) {
                first = now.iter().map(|(r, (s, _))| (*r, s.clone())).collect();
            }
            continue;
        };
        // Counters grew since the first scrape, and the rate gauges (0 for their first second) show it.
        let rates = ["genepi_learner_steps_per_second", "genepi_actor_decisions_per_second"];
        if moving.iter().all(|(r, n)| total(&now[r].0, n) > total(&before[r], n))
            && total(&now["learner"].0, rates[0]) > 0.0
            && total(&now["actor"].0, rates[1]) > 0.0
        {
            let series = &now["replay"].0;
            assert!(
                series.keys().any(|k| k.contains("shard=\"replay-") && k.contains("table=\"shared\"")),
                "{series:?}"
            );
            assert!(now["actor"].0.keys().any(|k| k.contains("actor=\"actor-")), "{:?}", now["actor"].0);
            break;
        }
    }
    drop(p);

    let log = std::fs::read_to_string(&actor_log).unwrap();
    let lines: Vec<serde_json::Value> =
        log.lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect();
    assert!(!lines.is_empty());
    for l in &lines {
        assert_eq!(l["role"], "actor", "{l}");
        assert!(l["id"].as_str().unwrap().starts_with("actor-") && !l["id"].as_str().unwrap().contains('{'), "{l}");
    }
    assert!(lines.iter().any(|l| l["message"].as_str().unwrap().contains("driving")), "{log}");
}
