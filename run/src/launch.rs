//! `genepi launch`: a [`RunPlan`] as local processes on loopback (the replay shards, the learner, the
//! evaluator and the actors), with ports chosen automatically and logs prefixed by role. [`prepare`]
//! turns the plan into command lines (the only translation, so that `genepi train` and `genepi
//! launch` start the same parts with the same seeds); [`run`] supervises them: a child that dies is
//! restarted with backoff, up to a restart budget (a shard restores its checkpoint, the learner resumes
//! from its own), each restart logged and counted in `supervision.json`; everything is torn down on
//! Ctrl-C or when the learner stops (a milestone, the time limit).

use crate::error::{Error, Result};
use crate::plan::RunPlan;
use genepi_learner::summary::Summary;
use genepi_proto::Backoff;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::{Child, Command};

/// How to launch a plan.
#[derive(Debug, Clone)]
pub struct LaunchOptions {
    /// The `genepi` binary every child runs.
    pub exe: PathBuf,
    /// The run folder (the plan's config is written there as `launch.toml`).
    pub out: PathBuf,
    /// Restarts of one child before it is given up.
    pub max_restarts: u32,
    /// Seconds between the learner's and the shards' checkpoints (what a restarted one resumes from).
    pub checkpoint_every_s: f64,
    /// Seconds the processes get to stop cleanly before they are killed.
    pub grace_s: f64,
    /// Prometheus metrics for every child on 127.0.0.1 from this port up: the learner on it, the
    /// evaluator on the next, then the shards, then the actors.
    pub metrics_base_port: Option<u16>,
    /// Continue the run in `out` from its checkpoints: the learner starts with `--resume` (when its
    /// checkpoint is there), the shards restore theirs.
    pub resume: bool,
}

/// One child: its role name (`replay-0`, `learner`, `evaluator`, `actor-3`) and its arguments.
#[derive(Debug, Clone, PartialEq)]
pub struct ChildSpec {
    /// Role name (log prefix, token choice, restart policy).
    pub role: String,
    /// Arguments of the `genepi` binary.
    pub args: Vec<String>,
}

/// What [`prepare`] made: the children in start order, and the addresses they serve on.
#[derive(Debug, Clone)]
pub struct Prepared {
    /// Shards, learner, evaluator, actors.
    pub children: Vec<ChildSpec>,
    /// The learner's URL.
    pub learner_url: String,
    /// The shards' URLs.
    pub replay_urls: Vec<String>,
}

/// `--metrics-listen` for the child at `offset` from the base port (nothing without a base port).
fn metrics_flag(base: Option<u16>, offset: usize) -> Result<Vec<String>> {
    let Some(base) = base else { return Ok(Vec::new()) };
    let port = u16::try_from(usize::from(base) + offset).map_err(|_| Error::Flag {
        flag: format!("--metrics-base-port {base}"),
        problem: "the ports of every child must stay below 65536".into(),
    })?;
    Ok(vec!["--metrics-listen".into(), format!("127.0.0.1:{port}")])
}

/// Writes `value` as TOML into `file`, a file a child reads.
fn write_toml(file: &Path, value: &impl serde::Serialize) -> Result<()> {
    let text = toml::to_string(value)
        .map_err(|e| Error::ConfigText { path: Some(file.to_path_buf()), problem: e.to_string() })?;
    std::fs::write(file, text).map_err(Error::io("writing", file))
}

/// A free port on loopback.
pub fn free_port() -> Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").map_err(Error::system("binding a free loopback port"))?;
    Ok(listener.local_addr().map_err(Error::system("binding a free loopback port"))?.port())
}

/// Writes the files the children read into `opts.out` (`launch.toml`, one `replay-<s>.toml` per
/// shard) and returns their command lines; `port` picks each server's loopback port.
pub fn prepare(plan: &RunPlan, opts: &LaunchOptions, mut port: impl FnMut() -> Result<u16>) -> Result<Prepared> {
    let out = &opts.out;
    let plan = plan.clone().with_run_dir(out).with_checkpoints(out, opts.checkpoint_every_s);
    let cfg = &plan.config;
    let s = |v: &dyn ToString| v.to_string();
    let path = |p: &Path| p.display().to_string();
    let launch_cfg = out.join("launch.toml");
    write_toml(&launch_cfg, cfg)?;
    // Refuse a base port whose last child would not fit before anything starts.
    metrics_flag(opts.metrics_base_port, 1 + plan.shards.len() + plan.actors.len())?;
    let mut children = Vec::new();
    let mut replay_urls = Vec::new();
    for (k, shard) in plan.shards.iter().enumerate() {
        let p = port()?;
        let file = out.join(format!("{}.toml", shard.id));
        write_toml(&file, &shard.server)?;
        let mut a: Vec<String> = vec!["replay".into(), "--listen".into(), format!("127.0.0.1:{p}")];
        a.extend(["--config".into(), path(&file), "--id".into(), shard.id.clone()]);
        a.extend(metrics_flag(opts.metrics_base_port, 2 + k)?);
        children.push(ChildSpec { role: shard.id.clone(), args: a });
        replay_urls.push(format!("http://127.0.0.1:{p}"));
    }
    let replay = replay_urls.join(",");
    let lport = port()?;
    let learner_url = format!("http://127.0.0.1:{lport}");
    let l = &plan.learner;
    let ckpt = l.checkpoint_dir.as_deref().expect("with_checkpoints above gave the learner a checkpoint folder");
    let mut la: Vec<String> = vec!["learner".into(), "--listen".into(), format!("127.0.0.1:{lport}")];
    la.extend(["--replay".into(), replay.clone(), "--config".into(), path(&launch_cfg), "--out".into(), path(out)]);
    la.extend(["--quiet".into(), "--checkpoint-dir".into(), path(ckpt)]);
    la.extend(["--checkpoint-every-s".into(), s(&l.checkpoint_every_s)]);
    la.push(
        if l.stop_on_qualification {
            "--stop-on-qualification"
        } else if l.stop_on_discrimination {
            "--stop-on-discrimination"
        } else if l.stop_on_convergence {
            "--stop-on-convergence"
        } else {
            "--no-stop"
        }
        .into(),
    );
    la.extend(metrics_flag(opts.metrics_base_port, 0)?);
    if opts.resume {
        la = resume_args(&la);
    }
    children.push(ChildSpec { role: "learner".into(), args: la });
    let mut ea: Vec<String> = vec!["evaluator".into(), "--learner".into(), learner_url.clone()];
    ea.extend(["--config".into(), path(&launch_cfg)]);
    ea.extend(metrics_flag(opts.metrics_base_port, 1)?);
    children.push(ChildSpec { role: plan.evaluator.id.clone(), args: ea });
    for (k, a) in plan.actors.iter().enumerate() {
        let mut aa: Vec<String> = vec!["actor".into(), "--learner".into(), learner_url.clone()];
        aa.extend(["--replay".into(), replay.clone(), "--agents".into(), s(&a.agents)]);
        aa.extend([
            "--vehicles".into(),
            s(&a.actor.max_vehicles_per_segment),
            "--first-agent".into(),
            s(&a.first_agent),
        ]);
        aa.extend(["--id".into(), a.id.clone(), "--seed".into(), s(&a.seed), "--config".into(), path(&launch_cfg)]);
        aa.extend(metrics_flag(opts.metrics_base_port, 2 + plan.shards.len() + k)?);
        children.push(ChildSpec { role: a.id.clone(), args: aa });
    }
    Ok(Prepared { children, learner_url, replay_urls })
}

/// A child process and how to start it again.
struct Proc {
    role: String,
    args: Vec<String>,
    /// `None` while it waits for its restart.
    child: Option<Child>,
    restarts: u32,
    /// When it may be started again (backoff).
    restart_at: Option<tokio::time::Instant>,
    /// Given up: no more restarts.
    gone: bool,
    /// The wait before its next restart.
    backoff: Backoff,
}

impl Proc {
    fn start(exe: &Path, role: String, args: Vec<String>, tokens: &Tokens) -> Result<Self> {
        let child = spawn(exe, &role, &args, tokens)?;
        Ok(Self {
            role,
            args,
            child: Some(child),
            restarts: 0,
            restart_at: None,
            gone: false,
            backoff: restart_backoff(),
        })
    }
}

/// The wait before each restart of one child: 0.5 s doubling, at most 10 s.
fn restart_backoff() -> Backoff {
    Backoff::new(Duration::from_millis(500), Duration::from_secs(10))
}

/// A restarted learner continues from its checkpoint when it has written one: `--checkpoint-dir D`
/// becomes `--resume D`.
fn resume_args(args: &[String]) -> Vec<String> {
    let mut out = args.to_vec();
    if let Some(i) = out.iter().position(|a| a == "--checkpoint-dir")
        && let Some(dir) = out.get(i + 1)
        && genepi_learner::checkpoint::path_in(Path::new(dir)).exists()
    {
        out[i] = "--resume".into();
    }
    out
}

/// Makes a file readable by its owner only (on Unix).
fn restrict_to_owner(path: &Path) {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let _ = std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o600));
    }
    #[cfg(not(unix))]
    let _ = path;
}

/// One fresh token per role for this launch: each child gets only the tokens its role needs.
#[derive(Debug, Clone)]
struct Tokens {
    actor: String,
    evaluator: String,
    learner: String,
    operator: String,
}

/// Every token variable a child could read, removed before its own are set.
const TOKEN_VARS: &[&str] = &[
    "GENEPI_TOKEN",
    "GENEPI_TOKEN_FILE",
    "GENEPI_TOKENS_FILE",
    "GENEPI_ACTOR_TOKEN",
    "GENEPI_EVALUATOR_TOKEN",
    "GENEPI_LEARNER_TOKEN",
    "GENEPI_OPERATOR_TOKEN",
];

impl Tokens {
    fn fresh() -> Self {
        let one = || -> String {
            use rand::Rng;
            rand::rng().random::<[u8; 24]>().iter().map(|b| format!("{b:02x}")).collect()
        };
        Self { actor: one(), evaluator: one(), learner: one(), operator: one() }
    }

    /// The environment of a child of `role`: the tokens its server accepts, and the one it presents.
    fn env(&self, role: &str) -> Vec<(&'static str, String)> {
        let kind = role.split('-').next().unwrap_or(role);
        match kind {
            "replay" => vec![
                ("GENEPI_ACTOR_TOKEN", self.actor.clone()),
                ("GENEPI_LEARNER_TOKEN", self.learner.clone()),
                ("GENEPI_OPERATOR_TOKEN", self.operator.clone()),
            ],
            "learner" => vec![
                ("GENEPI_ACTOR_TOKEN", self.actor.clone()),
                ("GENEPI_EVALUATOR_TOKEN", self.evaluator.clone()),
                ("GENEPI_LEARNER_TOKEN", self.learner.clone()),
                ("GENEPI_OPERATOR_TOKEN", self.operator.clone()),
            ],
            "evaluator" => vec![("GENEPI_TOKEN", self.evaluator.clone())],
            _ => vec![("GENEPI_TOKEN", self.actor.clone())],
        }
    }
}

fn spawn(exe: &Path, role: &str, args: &[String], tokens: &Tokens) -> Result<Child> {
    let mut cmd = Command::new(exe);
    for v in TOKEN_VARS {
        cmd.env_remove(v);
    }
    let mut child = cmd
        .args(args)
        .envs(tokens.env(role))
        .env("NO_COLOR", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .map_err(Error::system(format!("starting {role} ({})", exe.display())))?;
    for pipe in [
        child.stdout.take().map(|p| Box::new(p) as Box<dyn tokio::io::AsyncRead + Unpin + Send>),
        child.stderr.take().map(|p| Box::new(p) as _),
    ]
    .into_iter()
    .flatten()
    {
        let role = role.to_owned();
        tokio::spawn(async move {
            let mut lines = BufReader::new(pipe).lines();
            while let Ok(Some(line)) = lines.next_line().await {
                eprintln!("[{role}] {line}");
            }
        });
    }
    Ok(child)
}

/// Asks a child to stop with SIGTERM (via `kill`, no unsafe signal calls).
async fn terminate(child: &Child) {
    if let Some(pid) = child.id() {
        let _ = Command::new("kill").arg("-TERM").arg(pid.to_string()).status().await;
    }
}

/// Stops the children in the order the data flows, within `grace` in all: the actors and the evaluator
/// first (an actor sends what its outbox holds and reports its final account while the shards and the
/// learner still answer), then the learner (its last row and accounting with the shards up), the
/// shards last (their final checkpoints). A child still running at the deadline is killed.
async fn teardown(procs: &mut [Proc], grace: Duration) {
    let deadline = tokio::time::Instant::now() + grace;
    for stage in [&["actor", "evaluator"][..], &["learner"], &["replay"]] {
        let in_stage = |p: &Proc| stage.iter().any(|s| p.role.starts_with(s));
        for c in procs.iter().filter(|p| in_stage(p)).filter_map(|p| p.child.as_ref()) {
            terminate(c).await;
        }
        for p in procs.iter_mut().filter(|p| in_stage(p)) {
            let Some(c) = p.child.as_mut() else { continue };
            if tokio::time::timeout_at(deadline, c.wait()).await.is_err() {
                tracing::warn!(role = %p.role, "did not stop within the grace period; killing it");
                let _ = c.kill().await;
            }
        }
    }
}

/// `supervision.json` in the run folder: restarts per child so far.
fn write_supervision(out: &Path, restarts: &std::collections::BTreeMap<String, u32>) {
    let text = serde_json::json!({ "restarts": restarts, "total": restarts.values().sum::<u32>() });
    if let Err(e) = std::fs::write(out.join("supervision.json"), format!("{text:#}\n")) {
        tracing::warn!(error = %e, "could not write supervision.json");
    }
}

/// Launches `plan` as `opts` says and supervises it until the learner stops (its summary) or
/// SIGINT/SIGTERM: then every child is stopped in order, and the summary is the one the learner wrote
/// when it was stopped (stopped by `shutdown`), [`Error::Interrupted`] when it wrote none.
pub fn run(plan: &RunPlan, opts: &LaunchOptions) -> Result<Summary> {
    let started = std::time::SystemTime::now();
    let out = &opts.out;
    std::fs::create_dir_all(out).map_err(Error::io("creating run folder", out))?;
    let prepared = prepare(plan, opts, free_port)?;
    crate::runtime::build("genepi-launch")?.block_on(async move {
        // Fresh tokens for this launch, one per role: the children require them of each other.
        let token = Tokens::fresh();
        let tokens_file = out.join("tokens.toml");
        std::fs::write(
            &tokens_file,
            format!(
                "# This launch's tokens (genepi --tokens-file / --token-file); readable by its owner only.\noperator = \"{}\"\n",
                token.operator
            ),
        )
        .map_err(Error::io("writing", &tokens_file))?;
        restrict_to_owner(&tokens_file);
        let exe = &opts.exe;
        let mut procs: Vec<Proc> = Vec::new();
        for c in prepared.children {
            procs.push(Proc::start(exe, c.role, c.args, &token)?);
        }
        tracing::info!(run = %out.display(), learner = %prepared.learner_url, shards = ?prepared.replay_urls, actors = plan.actors.len(), "launched");

        let grace = Duration::from_secs_f64(opts.grace_s);
        let signal = crate::shutdown::signal();
        tokio::pin!(signal);
        let mut restarts: std::collections::BTreeMap<String, u32> = Default::default();
        let outcome: Result<()> = loop {
            tokio::select! {
                _ = &mut signal => break Err(Error::Interrupted),
                _ = tokio::time::sleep(Duration::from_millis(200)) => {}
            }
            let mut done = None;
            for p in procs.iter_mut().filter(|p| !p.gone) {
                // A child waiting for its restart.
                if p.child.is_none() {
                    if p.restart_at.is_some_and(|t| tokio::time::Instant::now() >= t) {
                        let a = if p.role == "learner" { resume_args(&p.args) } else { p.args.clone() };
                        let resumed = a.iter().any(|x| x == "--resume");
                        p.child = Some(spawn(exe, &p.role, &a, &token)?);
                        p.restart_at = None;
                        tracing::warn!(role = %p.role, restart = p.restarts, resumed, "restarted");
                    }
                    continue;
                }
                let Some(Ok(Some(status))) = p.child.as_mut().map(|c| c.try_wait()) else { continue };
                p.child = None;
                if p.role == "learner" && status.success() {
                    // It stopped by its rule (a milestone or the time limit).
                    done = Some(Ok(()));
                    break;
                }
                if p.restarts < opts.max_restarts {
                    p.restarts += 1;
                    let wait = p.backoff.next_wait();
                    p.restart_at = Some(tokio::time::Instant::now() + wait);
                    restarts.insert(p.role.clone(), p.restarts);
                    tracing::warn!(role = %p.role, %status, restart = p.restarts, ?wait, "child died; restarting it");
                    write_supervision(out, &restarts);
                } else {
                    tracing::error!(role = %p.role, %status, restarts = p.restarts, "child died too often; giving it up");
                    p.gone = true;
                    if p.role == "learner" {
                        let problem = format!("exited with {status} after {} restarts", p.restarts);
                        done = Some(Err(Error::Ended { role: "the learner".into(), problem }));
                        break;
                    }
                }
            }
            if let Some(d) = done {
                break d;
            }
        };
        teardown(&mut procs, grace).await;
        let file = out.join("summary.json");
        match outcome {
            Err(Error::Interrupted) => {
                // A summary from before this launch (a resumed run's) is not this stop's.
                let written = file.metadata().and_then(|m| m.modified()).is_ok_and(|t| t >= started);
                if !written {
                    return Err(Error::Interrupted);
                }
            }
            other => other?,
        }
        Summary::read(&file).map_err(|e| Error::Ended {
            role: "the learner".into(),
            problem: format!("stopped, but {} is unreadable: {e}", file.display()),
        })
    })
}

#[cfg(test)]
mod tests {
    use super::{Tokens, metrics_flag, restart_backoff, resume_args};

    #[test]
    fn restarts_back_off_and_a_learner_resumes_only_from_a_checkpoint_it_has() {
        let mut b = restart_backoff();
        let waits: Vec<u64> = (0..8).map(|_| b.next_wait().as_millis() as u64).collect();
        assert_eq!(waits, [500, 1000, 2000, 4000, 8000, 10_000, 10_000, 10_000]);
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path().display().to_string();
        let args: Vec<String> = ["learner", "--checkpoint-dir", &d, "--quiet"].map(String::from).to_vec();
        assert_eq!(resume_args(&args), args, "no checkpoint yet: a fresh start");
        std::fs::write(genepi_learner::checkpoint::path_in(dir.path()), b"x").unwrap();
        assert_eq!(resume_args(&args)[1], "--resume");
    }

    #[test]
    fn each_child_gets_only_its_roles_tokens() {
        let t = Tokens::fresh();
        let names = |role: &str| t.env(role).into_iter().map(|(k, _)| k).collect::<Vec<_>>();
        assert_eq!(names("actor-3"), ["GENEPI_TOKEN"]);
        assert_eq!(t.env("actor-0")[0].1, t.actor);
        assert_eq!(t.env("evaluator")[0].1, t.evaluator);
        assert!(!names("replay-1").contains(&"GENEPI_EVALUATOR_TOKEN"));
        assert!(names("learner").contains(&"GENEPI_LEARNER_TOKEN"));
        let all = [&t.actor, &t.evaluator, &t.learner, &t.operator];
        assert!(all.iter().enumerate().all(|(i, a)| all[i + 1..].iter().all(|b| a != b)), "distinct tokens");
    }

    #[test]
    fn metrics_ports_follow_the_base() {
        assert!(metrics_flag(None, 3).unwrap().is_empty());
        assert_eq!(metrics_flag(Some(9400), 3).unwrap(), ["--metrics-listen", "127.0.0.1:9403"]);
        assert!(metrics_flag(Some(65535), 1).unwrap_err().to_string().contains("below 65536"));
    }
}
