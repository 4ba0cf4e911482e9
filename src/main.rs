//! The `genepi` binary: records its commit, parses the command line (the `genepi-cli` crate), installs
//! the log subscriber, runs the command.

use clap::Parser;
use genepi_cli::cli::Cli;
use std::process::ExitCode;

/// Variables read once per process, at its start; a user who sets one keeps their value.
/// - candle sizes its CPU pools (elementwise ops, matmul parallelism) from the first two. One thread per
///   role is fastest for these network sizes on 2 cores, and leaves the other core to the actors.
/// - mimalloc returns freed memory to the kernel 10 ms after it is freed (`MIMALLOC_PURGE_DELAY`, its
///   default 10) and faults it in again at the next use: every actor decision and evaluation round
///   reallocates the same tensors, so resident memory sawed (an actor 41–50 MiB and ~3,400 page faults
///   a second; the evaluator 44–105 MiB, each driving test). Kept for 10 s, the pages are reused
///   instead: memory stays at the working set's high mark and faults stop. Arenas wait 1 × that delay
///   (`MIMALLOC_ARENA_PURGE_MULT`, default 10 ×: 100 s), so that memory a burst took (a shard taking
///   every write while the other is down) goes back within 10 s too (docs/BENCHMARKS.md, "Reliability").
const PROCESS_ENV: [(&str, &str); 4] = [
    ("CANDLE_NUM_THREADS", "1"),
    ("RAYON_NUM_THREADS", "1"),
    ("MIMALLOC_PURGE_DELAY", "10000"),
    ("MIMALLOC_ARENA_PURGE_MULT", "1"),
];

/// Re-runs this program with the variables of [`PROCESS_ENV`] set when some are missing (setting them
/// in-process would need `unsafe`, and come too late for the allocator). Returns the exit code to use
/// when it did.
fn with_process_env() -> Option<ExitCode> {
    if PROCESS_ENV.iter().all(|(k, _)| std::env::var_os(k).is_some()) {
        return None;
    }
    let exe = std::env::current_exe().ok()?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(std::env::args_os().skip(1));
    for (k, v) in PROCESS_ENV {
        if std::env::var_os(k).is_none() {
            cmd.env(k, v);
        }
    }
    #[cfg(unix)]
    {
        use std::os::unix::process::CommandExt;
        let err = cmd.exec();
        eprintln!("warning: could not re-run with {PROCESS_ENV:?}: {err}; continuing with the defaults");
        None
    }
    #[cfg(not(unix))]
    {
        match cmd.status() {
            Ok(s) => Some(ExitCode::from(s.code().unwrap_or(1) as u8)),
            Err(_) => None,
        }
    }
}

fn main() -> ExitCode {
    if let Some(code) = with_process_env() {
        return code;
    }
    // A reader that closes stdout early (`genepi sim | head -1`) ends the command quietly with the
    // status of a SIGPIPE, as for other Unix tools, instead of a panic: `print!` panics with this message
    // when stdout is gone (and the binary may not restore SIGPIPE's default action: no unsafe code).
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p.downcast_ref::<String>().map(String::as_str).or_else(|| p.downcast_ref::<&str>().copied());
        if msg.is_some_and(|m| m.starts_with("failed printing to stdout") && m.contains("Broken pipe")) {
            std::process::exit(141);
        }
        default_hook(info);
    }));
    // Before parsing: `--version` prints it.
    genepi_policy::build::set_commit(env!("GENEPI_GIT_COMMIT"));
    let cli = Cli::parse();
    let logging = cli
        .identity()
        .and_then(|who| genepi_run::logging::init(&cli.log, cli.log_format, who).map_err(|e| anyhow::anyhow!(e)));
    if let Err(e) = logging {
        eprintln!("error: {}", report(&e));
        return ExitCode::FAILURE;
    }
    match cli.run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", report(&e));
            ExitCode::FAILURE
        }
    }
}

/// `e` and each of its causes that its message does not already give (the crates' errors say their
/// cause in their message and also return it as their `source()`; contexts added here do not).
fn report(e: &anyhow::Error) -> String {
    let mut text = e.to_string();
    for cause in e.chain().skip(1) {
        let c = cause.to_string();
        if !text.contains(&c) {
            text.push_str(": ");
            text.push_str(&c);
        }
    }
    text
}

/// mimalloc: candle allocates a fresh buffer per tensor op; glibc returns large ones to the kernel and
/// pays page faults on every learner step (mimalloc's purge delay: [`PROCESS_ENV`]).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
