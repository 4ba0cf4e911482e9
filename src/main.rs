//! The `genepi` binary: re-runs itself with the process variables (`genepi_run::runtime::PROCESS_ENV`),
//! records its commit, parses the command line (the `genepi-cli` crate), installs the log subscriber,
//! runs the command and prints its error with the causes the message does not already give.

use clap::Parser;
use genepi_cli::cli::Cli;
use std::process::ExitCode;

fn main() -> ExitCode {
    if let Some(code) = genepi_run::runtime::with_process_env() {
        return ExitCode::from(code);
    }
    genepi_run::runtime::quiet_on_closed_stdout();
    // Before parsing: `--version` prints it.
    genepi_policy::build::set_commit(env!("GENEPI_GIT_COMMIT"));
    let cli = Cli::parse();
    let logging = cli
        .identity()
        .and_then(|who| genepi_run::logging::init(&cli.log, cli.log_format, who).map_err(|e| anyhow::anyhow!(e)));
    if let Err(e) = logging {
        eprintln!("error: {}", genepi_report::error_text(e.as_ref()));
        return ExitCode::FAILURE;
    }
    match cli.run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", genepi_report::error_text(e.as_ref()));
            ExitCode::FAILURE
        }
    }
}

/// mimalloc: candle allocates a fresh buffer per tensor op; glibc returns large ones to the kernel and
/// pays page faults on every learner step (mimalloc's purge delay: `genepi_run::runtime::PROCESS_ENV`).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
