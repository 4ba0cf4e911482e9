//! The `genepi` binary: re-runs itself with the process variables (`genepi_run::runtime::PROCESS_ENV`),
//! records its commit, parses the command line (the `genepi-cli` crate), installs
//! the log subscriber, runs the command.

use clap::Parser;
use genepi_cli::cli::Cli;
use std::process::ExitCode;

fn main() -> ExitCode {
    if let Some(code) = genepi_run::runtime::with_process_env() {
        return ExitCode::from(code);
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
