//! How the acting role runs its compute: on one core; and what a panicked thread said.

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

/// What a panicked thread said, for its error: the panic message when it is text.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    let text = payload.downcast_ref::<&str>().copied().or_else(|| payload.downcast_ref::<String>().map(String::as_str));
    match text {
        Some(t) => format!("panicked: {t}"),
        None => "panicked".into(),
    }
}
