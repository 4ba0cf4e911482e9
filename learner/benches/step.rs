//! Learner steps per second at batch 64 with the D2RL 4×256 networks.
//!
//! `cargo bench -p genepi-learner --bench step`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use genepi_learner::{Learner, LearnerConfig};
use genepi_policy::{NetworkConfig, Sharing};
use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A batch of plausible random transitions.
pub fn random_batch(n: usize, seed: u64) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::with_capacity(11, 1, n);
    for i in 0..n {
        let o: Vec<f32> = (0..11).map(|_| rng.random_range(0.0..1.5)).collect();
        let o2: Vec<f32> = (0..11).map(|_| rng.random_range(0.0..1.5)).collect();
        t.push(TransitionRef {
            observation: &o,
            action: &[rng.random_range(-1.0..1.0)],
            reward: rng.random_range(-1.0..1.0),
            discount: if i % 17 == 0 { 0.0 } else { 0.85f32.powi(5) },
            next_observation: &o2,
            agent_id: 0,
            policy_version: 0,
        })
        .unwrap();
    }
    t
}

fn bench(c: &mut Criterion) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let mut g = c.benchmark_group("learner");
    g.throughput(Throughput::Elements(1));
    let batch = random_batch(64, 1);
    let mut learner = Learner::new(LearnerConfig::default(), NetworkConfig::default(), Sharing::Shared, 10, 1).unwrap();
    g.bench_function("d4pg_step_batch64_1thread", |b| {
        b.iter(|| pool.install(|| learner.step(0, &batch, None).unwrap()))
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
