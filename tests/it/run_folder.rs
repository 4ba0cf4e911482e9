//! The run folder of `genepi train`: build metadata, TensorBoard events, checkpoints, and `--resume`
//! continuing a run where it stopped.

use genepi_learner::summary::Summary;
use genepi_run::config::Config;
use genepi_run::{TrainOptions, train_with};
use std::path::Path;

/// 3 agents on a 600 m road for a few seconds: small enough for CI.
fn config(seconds: f64) -> Config {
    let mut cfg = Config::default();
    cfg.run.agents = 3;
    cfg.run.seed = 4;
    cfg.road.length_m = 600.0;
    cfg.run.max_minutes = seconds / 60.0;
    (cfg.run.stop_on_convergence, cfg.run.stop_on_discrimination, cfg.run.stop_on_qualification) =
        (false, false, false);
    cfg
}

/// The TFRecords of an event file: checks the framing (lengths) and returns each record's bytes.
fn records(path: &Path) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let mut rest = &bytes[..];
    let mut out = Vec::new();
    while !rest.is_empty() {
        assert!(rest.len() >= 16, "a truncated record in {}", path.display());
        let len = u64::from_le_bytes(rest[..8].try_into().unwrap()) as usize;
        out.push(rest[12..12 + len].to_vec());
        rest = &rest[16 + len..];
    }
    out
}

fn event_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut v: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.file_name().unwrap().to_string_lossy().starts_with("events.out.tfevents."))
        .collect();
    v.sort();
    v
}

fn last_wall_time(metrics: &str) -> f64 {
    genepi_learner::metrics_csv::MetricsTable::parse(metrics).last("wall_time_s").unwrap()
}

#[test]
fn a_train_run_records_its_build_and_events_and_resumes_where_it_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let opts = TrainOptions { checkpoint_every_s: Some(300.0), ..Default::default() };
    genepi_policy::build::set_commit(env!("GENEPI_GIT_COMMIT"));
    let first = train_with(&config(4.0), &run, &opts, |_| {}).unwrap();
    assert!(first.learner_steps > 0, "{first:?}");

    // Which genepi made it: the commit this process set, as the binary does.
    let commit = genepi_policy::build::commit();
    assert_eq!(commit, env!("GENEPI_GIT_COMMIT"));
    let toml = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(toml.starts_with(&format!("# written by genepi {}", genepi_policy::build::description())), "{toml}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(json["git_commit"], commit);
    assert_eq!(json["genepi_version"], genepi_policy::build::VERSION);
    let policy = std::fs::read(run.join("policy.safetensors")).unwrap();
    let set = genepi_policy::PolicySet::from_bytes(&policy, &candle_core::Device::Cpu).unwrap();
    assert_eq!(set.build.as_ref().map(|b| b.git_commit.as_str()), Some(commit));
    // config.toml is still a config.
    Config::load_or_default(Some(&run.join("config.toml")), None).unwrap();

    // TensorBoard events: the version record, then scalars (the names are in the payload).
    let files = event_files(&run);
    assert_eq!(files.len(), 1);
    let recs = records(&files[0]);
    assert!(recs[0].windows(13).any(|w| w == b"brain.Event:2"));
    let has = |tag: &[u8]| recs.iter().any(|r| r.windows(tag.len()).any(|w| w == tag));
    for tag in ["losses/critic", "learner/steps_per_second", "replay/size", "eval/mean_score", "episodes/return_mean"] {
        assert!(has(tag.as_bytes()), "no {tag} in the events");
    }

    // Checkpoints in the run folder, then --resume: same step onwards, appended rows, continued clock.
    assert!(genepi_learner::checkpoint::path_in(&genepi_run::plan::learner_checkpoint_dir(&run)).is_file());
    let rows_before = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let resumed_opts = TrainOptions { resume: true, ..opts };
    let second = train_with(&config(3.0), &run, &resumed_opts, |_| {}).unwrap();
    assert!(second.learner_steps > first.learner_steps, "{} then {}", first.learner_steps, second.learner_steps);
    assert!(second.wall_time_s > first.wall_time_s + 2.0, "the clock continues: {second:?}");
    assert!(second.rounds > first.rounds, "rounds are counted over both lives");
    let rows_after = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    assert!(rows_after.starts_with(&rows_before), "rows are appended, not replaced");
    assert_eq!(rows_after.matches("wall_time_s,").count(), 1, "one header");
    assert!(last_wall_time(&rows_after) > last_wall_time(&rows_before));
    assert_eq!(event_files(&run).len(), 2, "one event file per learner start");
    let read_back = Summary::read(&run.join("summary.json")).unwrap();
    assert_eq!(read_back.learner_steps, second.learner_steps);
}

#[test]
fn the_binary_says_which_commit_built_it() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_genepi")).arg("--version").output().unwrap();
    let commit = env!("GENEPI_GIT_COMMIT");
    assert!(commit == "unknown" || (commit.len() >= 7 && commit.chars().all(|c| c.is_ascii_hexdigit())), "{commit}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.trim(), format!("genepi {}", genepi_policy::build::describe(commit)));
}

#[test]
fn resume_refuses_a_folder_without_a_run_or_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let genepi = |args: &[&str]| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_genepi")).args(args).output().unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
    };
    let d = dir.path().to_str().unwrap();
    let (code, err) = genepi(&["train", "--resume", d]);
    assert_eq!(code, Some(1));
    assert!(err.contains(&format!("--resume {d}: holds no run (no config.toml)")), "{err}");
    std::fs::write(dir.path().join("config.toml"), "[run]\nagents = 3\n").unwrap();
    let (code, err) = genepi(&["launch", "--resume", d]);
    assert_eq!(code, Some(1));
    assert!(err.contains("holds no learner checkpoint") && err.contains("learner-checkpoint"), "{err}");
    let (code, err) = genepi(&["train", "--resume", d, "--out", d]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("cannot be used with"), "{err}");
}

#[test]
fn a_killed_run_keeps_its_milestones_and_its_resume_continues_them() {
    use genepi_proto::Milestone;
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let bin = env!("CARGO_BIN_EXE_genepi");
    let out = run.to_str().unwrap();
    let args = [
        "train",
        "--agents",
        "3",
        "--seed",
        "1",
        "--no-stop",
        "--quiet",
        "--eval-every-s",
        "2",
        "--checkpoint-every-s",
        "1",
        // One learner thread: the tests beside this one keep a core.
        "--learner-threads",
        "1",
        "--out",
        out,
    ];
    let mut child = Command::new(bin).args(args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
    // Until the run has converged (its milestone policy is kept) and checkpointed since, then killed as a
    // crash would.
    let deadline = Instant::now() + Duration::from_secs(120);
    let summary = run.join("summary.json");
    let checkpoint = genepi_learner::checkpoint::path_in(&genepi_run::plan::learner_checkpoint_dir(&run));
    let modified = |p: &Path| p.metadata().and_then(|m| m.modified()).ok();
    loop {
        let kept = modified(&run.join("policy-converged.safetensors"));
        if summary.is_file() && kept.is_some() && modified(&checkpoint) > kept {
            break;
        }
        assert!(Instant::now() < deadline, "no convergence within 120 s");
        assert!(child.try_wait().unwrap().is_none(), "the run ended by itself");
        std::thread::sleep(Duration::from_millis(100));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let killed = Summary::read(&summary).unwrap();
    assert!(killed.reached(Milestone::Converged) && killed.stopped_by.is_none(), "{killed:?}");
    assert!(killed.learner_steps > 0 && killed.wall_time_s > 0.0, "{killed:?}");
    let version = killed.milestone_versions[&Milestone::Converged];
    // The resumed learner knows it converged in its first life: it stops at its first round, and the
    // milestone keeps its version and time.
    let status = Command::new(bin)
        .args(["train", "--resume", out, "--stop-on-convergence", "--quiet"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let resumed = Summary::read(&summary).unwrap();
    assert_eq!(resumed.milestone_versions[&Milestone::Converged], version);
    assert_eq!(resumed.time_to_convergence_s, killed.time_to_convergence_s);
    assert_eq!(resumed.stopped_by.map(|s| s.to_string()).as_deref(), Some("converged"), "{resumed:?}");
}

/// Ctrl-C stops `train` and `launch` as their own rule would: the learner writes its policy, its
/// checkpoint and its summary (stopped by `shutdown`), and the command prints it and ends with status 0.
#[test]
fn train_and_launch_stop_on_ctrl_c_with_their_summary() {
    use genepi_learner::summary::StopReason;
    use std::process::{Command, Stdio};
    use std::time::{Duration, Instant};
    let bin = env!("CARGO_BIN_EXE_genepi");
    for (command, extra) in [("train", &[][..]), ("launch", &["--actors", "1", "--shards", "1"][..])] {
        let dir = tempfile::tempdir().unwrap();
        let run = dir.path().join("run");
        let mut child = Command::new(bin)
            .arg(command)
            .args(extra)
            .args(["--agents", "3", "--seed", "1", "--no-stop", "--quiet", "--learner-threads", "1", "--out"])
            .arg(&run)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Until the learner has trained for a few seconds (metrics.csv gets a row a second).
        let deadline = Instant::now() + Duration::from_secs(90);
        let rows = || std::fs::read_to_string(run.join("metrics.csv")).map_or(0, |t| t.lines().count());
        while rows() < 4 {
            assert!(Instant::now() < deadline, "{command}: no metrics.csv rows within 90 s");
            assert!(child.try_wait().unwrap().is_none(), "{command} ended by itself");
            std::thread::sleep(Duration::from_millis(100));
        }
        let kill = Command::new("kill").args(["-INT", &child.id().to_string()]).status().unwrap();
        assert!(kill.success());
        let deadline = Instant::now() + Duration::from_secs(60);
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if Instant::now() > deadline {
                child.kill().unwrap();
                panic!("{command} did not stop within 60 s of SIGINT");
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        assert!(status.success(), "{command} after SIGINT: {status}");
        let summary = Summary::read(&run.join("summary.json")).unwrap();
        assert_eq!(summary.stopped_by, Some(StopReason::Shutdown), "{command}: {summary:?}");
        assert!(summary.learner_steps > 0, "{command}: {summary:?}");
        assert!(run.join("policy.safetensors").is_file(), "{command}: no policy.safetensors");
        // Its last checkpoint too: a stopped run can be resumed.
        let checkpoint = genepi_learner::checkpoint::path_in(&genepi_run::plan::learner_checkpoint_dir(&run));
        assert!(checkpoint.is_file(), "{command}: no learner checkpoint at {}", checkpoint.display());
    }
}
