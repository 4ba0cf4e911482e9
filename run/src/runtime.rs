//! The one tokio runtime builder of every role and command.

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
