//! How roles run their compute: on one core each.

use crate::error::{Error, Result};

/// Runs `f` inside a rayon pool of one thread, so that the policy's CPU kernels (rayon-parallel) take
/// one core: each actor and the evaluator is one core's worth of work beside the others on its host.
/// `name` names the work in the error if the pool cannot be built.
pub(crate) fn on_one_core<R: Send>(name: &str, f: impl FnOnce() -> Result<R> + Send) -> Result<R> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .map_err(|e| Error::thread(name, format!("its thread pool could not be built: {e}")))?;
    pool.install(f)
}

/// One core's worth of compute that lives as long as its owner: a rayon pool of one thread, so that the
/// policy's CPU kernels take one core and every job runs on the same thread. The evaluator runs all its
/// rounds and checks here: a pool (and a thread) per round, or the global pool, would spread its
/// allocations over new threads and so over new malloc arenas, each of which keeps the peak of the
/// checks' working set.
#[derive(Debug)]
pub(crate) struct OneCore {
    pool: rayon::ThreadPool,
}

impl OneCore {
    /// Starts the thread, named `name`.
    pub fn new(name: &str) -> Result<Self> {
        let thread = name.to_owned();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(move |_| thread.clone())
            .build()
            .map_err(|e| Error::thread(name, format!("its thread pool could not be built: {e}")))?;
        Ok(Self { pool })
    }

    /// Runs `f` on the thread and waits for it without blocking the runtime; a panic in `f` is an
    /// [`Error::Thread`] named `what`. Dropping the future leaves `f` to finish on its own.
    pub async fn run<R: Send + 'static>(
        &self,
        what: &str,
        f: impl FnOnce() -> Result<R> + Send + 'static,
    ) -> Result<R> {
        let (tx, rx) = tokio::sync::oneshot::channel();
        self.pool.spawn(move || {
            let _ = tx.send(std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)));
        });
        match rx.await {
            Ok(Ok(r)) => r,
            Ok(Err(payload)) => Err(Error::thread(what, panic_message(&*payload))),
            Err(_) => Err(Error::thread(what, "its thread ended without an answer")),
        }
    }
}

/// What a panicked thread said, for its error: the panic message when it is text.
pub(crate) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let text = payload.downcast_ref::<&str>().copied().or_else(|| payload.downcast_ref::<String>().map(String::as_str));
    match text {
        Some(t) => format!("panicked: {t}"),
        None => "panicked".into(),
    }
}
