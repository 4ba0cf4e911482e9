//! How the evaluator computes: on one thread, for its whole life.

use crate::error::{Error, Result};
use genepi_actor::threads::panic_message;

/// One core's worth of compute that lives as long as its owner: a rayon pool of one thread, so that the
/// policy's CPU kernels take one core and every job runs on the same thread: the evaluator runs its
/// rounds and its checks here, with no pool or thread built per round.
#[derive(Debug)]
pub struct OneCore {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn jobs_run_on_one_thread_and_a_panic_is_an_error() {
        let core = OneCore::new("test-core").unwrap();
        let id = || Ok(std::thread::current().id());
        let a = core.run("a", id).await.unwrap();
        assert_eq!(core.run("b", id).await.unwrap(), a, "one thread for every job");
        let e = core.run("boom", || -> Result<()> { panic!("it broke") }).await.unwrap_err();
        assert!(e.to_string().contains("boom") && e.to_string().contains("it broke"), "{e}");
        assert_eq!(core.run("c", id).await.unwrap(), a, "the thread outlives a job that panicked");
    }
}
