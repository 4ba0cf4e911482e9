//! Runs learner steps in a loop, for profilers: `cargo run --release -p genepi-learner --example profile_step -- 500`.

use genepi_learner::{Learner, LearnerConfig, random_batch};
use genepi_policy::{NetworkConfig, Sharing};

fn main() {
    let steps: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(300);
    let t = random_batch(64, 1);
    let threads = std::env::var("RAYON_NUM_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let mut learner = Learner::new(LearnerConfig::default(), NetworkConfig::default(), Sharing::Shared, 10, 1).unwrap();
    let start = std::time::Instant::now();
    pool.install(|| {
        for _ in 0..steps {
            learner.step(0, &t, None).unwrap();
        }
    });
    let dt = start.elapsed().as_secs_f64();
    println!("{steps} steps in {dt:.2} s: {:.2} ms/step, {:.0} steps/s", 1e3 * dt / steps as f64, steps as f64 / dt);
}

#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
