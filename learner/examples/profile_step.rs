//! Runs learner steps in a loop, for profilers: `cargo run --release -p genepi-learner --example profile_step -- 500`.

use genepi_learner::{Learner, LearnerConfig};
use genepi_policy::{NetworkConfig, Sharing};
use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let steps: usize = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(300);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut t = Transitions::with_capacity(11, 1, 64);
    for _ in 0..64 {
        let o: Vec<f32> = (0..11).map(|_| rng.random_range(0.0..1.5)).collect();
        t.push(TransitionRef {
            observation: &o,
            action: &[0.1],
            reward: 0.5,
            discount: 0.4,
            next_observation: &o,
            agent_id: 0,
            policy_version: 0,
        })
        .unwrap();
    }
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
