//! The one tokio runtime builder of every role and command, and the process variables every `genepi`
//! process runs with.

use crate::error::{Error, Result};

/// Worker threads of a role's runtime: the I/O (gRPC, decoding, replay) stays on two, so that on a
/// small machine the acting and learning threads keep their cores.
pub const IO_THREADS: usize = 2;

/// A multi-threaded runtime of [`IO_THREADS`] workers named `name`, with I/O and timers.
pub fn build(name: &str) -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(IO_THREADS)
        .thread_name(name)
        .enable_all()
        .build()
        .map_err(Error::system(format!("starting the {name} runtime")))
}

/// A runtime on the calling thread, for short client commands (`health`, `status`).
pub fn current_thread() -> Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(Error::system("starting a runtime"))
}

/// Variables read once per process, at its start; a user who sets one keeps their value.
/// - candle sizes its CPU pools (elementwise ops, matmul parallelism) from the first two. One thread per
///   role is fastest for these network sizes on 2 cores, and leaves the other core to the actors.
/// - mimalloc returns freed memory to the kernel 10 ms after it is freed (`MIMALLOC_PURGE_DELAY`, its
///   default 10) and faults it in again at the next use: every actor decision and evaluation round
///   reallocates the same tensors, so resident memory sawed (an actor 41–50 MiB and ~3,400 page faults
///   a second; the evaluator 44–105 MiB, each driving test). Kept for 10 s, the pages are reused
///   instead: memory stays at the working set's high mark and faults stop. Arenas wait 1 × that delay
///   (`MIMALLOC_ARENA_PURGE_MULT`, default 10 ×: 100 s), so that memory a burst took (a shard taking
///   every write while the other is down) goes back within 10 s too (docs/BENCHMARKS.md, "Reliability"). Tests and other programs that call this crate in-process run
///   with the libraries' defaults unless they set these themselves.
pub const PROCESS_ENV: [(&str, &str); 4] = [
    ("CANDLE_NUM_THREADS", "1"),
    ("RAYON_NUM_THREADS", "1"),
    ("MIMALLOC_PURGE_DELAY", "10000"),
    ("MIMALLOC_ARENA_PURGE_MULT", "1"),
];

/// Re-runs this program with the variables of [`PROCESS_ENV`] set when some are missing (setting them
/// in-process would need `unsafe`, and come too late for the allocator): the first thing a binary's
/// `main` does. On Unix the program is replaced and this returns only if that failed (`None`: go on
/// with the defaults); elsewhere it returns the child's exit status to end with.
pub fn with_process_env() -> Option<u8> {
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
            Ok(s) => Some(s.code().unwrap_or(1) as u8),
            Err(_) => None,
        }
    }
}

/// Makes a closed stdout (`genepi sim | head -1`) end the process quietly with a SIGPIPE's status (141),
/// as for other Unix tools, instead of a panic: `print!` panics with this message when stdout is gone,
/// and the binary may not restore SIGPIPE's default action (no unsafe code). Other panics go to the
/// hook that was installed before.
pub fn quiet_on_closed_stdout() {
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let p = info.payload();
        let msg = p.downcast_ref::<String>().map(String::as_str).or_else(|| p.downcast_ref::<&str>().copied());
        if msg.is_some_and(|m| m.starts_with("failed printing to stdout") && m.contains("Broken pipe")) {
            std::process::exit(141);
        }
        default_hook(info);
    }));
}
