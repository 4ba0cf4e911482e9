//! The commands that judge and report, through the binary: `genepi eval` on the road's scenarios,
//! `genepi drive-test`, `genepi report` of a bench folder, and `health`/`status` refusals. What each
//! writes (files, their rows, the figures) and what it refuses, naming the flag or field.

use crate::common::{genepi, ok, policy_file};
use genepi_learner::metrics_csv::{MetricsRow, MetricsWriter};
use genepi_learner::summary::Summary;
use genepi_policy::Sharing;
use serde_json::Value;
use std::path::Path;

fn json(path: &Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.get(1..4) == Some(b"PNG"))
}

fn failure(out: std::process::Output) -> String {
    assert!(!out.status.success(), "{}", String::from_utf8_lossy(&out.stdout));
    String::from_utf8(out.stderr).unwrap()
}

#[test]
fn eval_reads_each_road_scenario_into_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let policy = policy_file(dir.path());
    let out = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();

    // The human-driver reference: the policy and IDM on the same seeds, a row each.
    let stdout = ok(genepi(&[
        "eval",
        "--checkpoint",
        &policy,
        "--scenario",
        "idm",
        "--episodes",
        "2",
        "--agents",
        "4",
        "--out",
        &out("idm"),
    ]));
    assert!(stdout.contains("human-driver reference over 2 episode(s)"), "{stdout}");
    let reference = json(&dir.path().join("idm/reference.json"));
    let drivers: Vec<&str> = reference.as_array().unwrap().iter().map(|r| r["driver"].as_str().unwrap()).collect();
    assert_eq!(drivers, ["learned policy", "IDM"]);
    assert!(std::fs::read_to_string(dir.path().join("idm/reference.md")).unwrap().starts_with("| driver |"));
    let metrics = json(&dir.path().join("idm/metrics.json"));
    let runs: Vec<(&str, u64)> = metrics
        .as_array()
        .unwrap()
        .iter()
        .map(|m| (m["driver"].as_str().unwrap(), m["seed"].as_u64().unwrap()))
        .collect();
    assert_eq!(runs, [("policy", 1), ("policy", 2), ("idm", 1), ("idm", 2)]);
    let csv = std::fs::read_to_string(dir.path().join("idm/trajectories.csv")).unwrap();
    assert_eq!(csv.lines().next().unwrap(), genepi_qualify::readings::SAMPLE_COLUMNS);

    // The queue: both drivers' discharge readings, per seed.
    ok(genepi(&["eval", "--checkpoint", &policy, "--scenario", "queue", "--out", &out("queue")]));
    let queue = json(&dir.path().join("queue/queue_readings.json"));
    let drivers: Vec<&str> = queue.as_array().unwrap().iter().map(|q| q["driver"].as_str().unwrap()).collect();
    assert_eq!(drivers, ["learned policy", "IDM"]);

    // Heterogeneity with unseen accepted risks: the followers' readings carry the δ given, front first,
    // and the figures are drawn.
    let risks = [1.5, 2.8, 2.6, 2.4, 2.2];
    let list = risks.map(|r| r.to_string()).join(",");
    let stdout = ok(genepi(&[
        "eval",
        "--checkpoint",
        &policy,
        "--scenario",
        "heterogeneity",
        "--risk-thresholds",
        &list,
        "--out",
        &out("het"),
        "--plot",
    ]));
    assert!(stdout.contains("ordered as their δ: "), "{stdout}");
    let readings = json(&dir.path().join("het/risk_readings.json"));
    let deltas: Vec<f64> = readings.as_array().unwrap().iter().map(|r| r["delta"].as_f64().unwrap()).collect();
    assert_eq!(deltas.len(), risks.len());
    for (d, r) in deltas.iter().zip(risks) {
        assert!((d - r).abs() < 1e-6, "{deltas:?}");
    }
    for figure in ["policy-risk.png", "policy-speed.png", "policy-time-space.png"] {
        assert!(is_png(&dir.path().join("het").join(figure)), "{figure}");
    }

    // Refusals name what is wrong.
    let e = failure(genepi(&[
        "eval",
        "--checkpoint",
        &policy,
        "--scenario",
        "idm",
        "--risk-thresholds",
        "1,2",
        "--out",
        &out("x"),
    ]));
    assert!(e.contains("risk_thresholds") && e.contains("heterogeneity"), "{e}");
    let e = failure(genepi(&["eval", "--checkpoint", &policy, "--episodes", "0", "--out", &out("x")]));
    assert!(e.contains("--episodes"), "{e}");
}

#[test]
fn drive_test_gives_a_verdict_its_status_and_its_figures_agree_with() {
    let dir = tempfile::tempdir().unwrap();
    let stdout = ok(genepi(&["drive-test", "--idm", "--probes-only"]));
    assert!(stdout.contains("driving test of idm") && stdout.ends_with("verdict: PASS\n"), "{stdout}");

    let policy = policy_file(dir.path());
    let (report, figures) = (dir.path().join("report.json"), dir.path().join("figures"));
    let out = genepi(&[
        "drive-test",
        "--checkpoint",
        &policy,
        "--json",
        report.to_str().unwrap(),
        "--plot",
        figures.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8(out.stdout).unwrap();
    let r = json(&report);
    let passed = r["passed"].as_bool().unwrap();
    assert_eq!(out.status.success(), passed, "{stdout}");
    assert!(stdout.contains(if passed { "verdict: PASS" } else { "verdict: FAIL" }), "{stdout}");
    let cases = r["cases"].as_array().unwrap();
    assert!(!cases.is_empty());
    for c in cases {
        let name = c["name"].as_str().unwrap();
        assert!(stdout.contains(name), "the case table names {name}");
        assert!(is_png(&figures.join(format!("{name}.png"))), "{name}.png");
    }
}

#[test]
fn report_writes_table_2_and_figure_6_of_a_bench_folder() {
    let dir = tempfile::tempdir().unwrap();
    let bench = dir.path().join("bench");
    for (k, (sharing, converged_s)) in
        [(Sharing::Shared, Some(12.0)), (Sharing::Individual, None)].into_iter().enumerate()
    {
        let run = bench.join(format!("{sharing}-3a-s1"));
        std::fs::create_dir_all(&run).unwrap();
        let mut s = Summary::new(3, sharing, 1);
        (s.converged, s.time_to_convergence_s, s.steps_to_convergence) =
            (converged_s.is_some(), converged_s, Some(900));
        s.write(&run.join("summary.json")).unwrap();
        let mut w = MetricsWriter::create(&run.join("metrics.csv")).unwrap();
        for t in 1..=4 {
            let eval = genepi_proto::pb::EvaluationReport {
                worst_score: 0.2 * t as f32 - k as f32 * 0.1,
                ..Default::default()
            };
            w.row(&MetricsRow { wall_time_s: 5.0 * t as f64, eval: Some(eval), ..Default::default() }).unwrap();
        }
        w.flush().unwrap();
    }
    let stdout = ok(genepi(&["report", "--bench", bench.to_str().unwrap()]));
    assert!(stdout.contains("figure6-3agents.png"), "{stdout}");
    let csv = std::fs::read_to_string(bench.join("table2.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert!(rows[0].starts_with("agents,sharing,runs,converged,median_convergence_s"), "{csv}");
    assert!(rows[1].starts_with("3,shared,1,1,12.00,"), "{csv}");
    assert!(rows[2].starts_with("3,individual,1,0,,"), "{csv}");
    let md = std::fs::read_to_string(bench.join("table2.md")).unwrap();
    assert!(md.contains("| 3 | 0.20 |") && md.contains("no convergence"), "{md}");
    assert!(is_png(&bench.join("figure6-3agents.png")));

    let e = failure(genepi(&["report", "--bench", dir.path().join("none").to_str().unwrap()]));
    assert!(e.contains("--bench") && e.contains("no such folder"), "{e}");
}

#[test]
fn health_and_status_say_what_they_could_not_ask() {
    let e = failure(genepi(&["health", "ftp://x:1"]));
    assert!(e.contains("ftp://x:1") && e.contains("expected host:port"), "{e}");
    let e = failure(genepi(&["health", "http://x:1/metrics", "--timeout-s", "0"]));
    assert!(e.contains("--timeout-s"), "{e}");
    let port = crate::common::free_port();
    for cmd in ["health", "status"] {
        let url = format!("http://127.0.0.1:{port}");
        let e = failure(genepi(&[cmd, &url, "--timeout-s", "2"]));
        assert!(e.contains(&url), "{cmd}: {e}");
    }
    let no_target = std::process::Command::new(env!("CARGO_BIN_EXE_genepi"))
        .arg("health")
        .env_remove("GENEPI_REPLAY_LISTEN")
        .env_remove("GENEPI_LEARNER_LISTEN")
        .env_remove("GENEPI_POLICY_LISTEN")
        .env_remove("GENEPI_METRICS_LISTEN")
        .output()
        .unwrap();
    let e = failure(no_target);
    assert!(e.contains("nothing to check") && e.contains("GENEPI_METRICS_LISTEN"), "{e}");
}
