//! Learner steps per second at batch 64 with the D2RL 4×256 networks.
//!
//! `cargo bench -p genepi-learner --bench step`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use genepi_learner::{Learner, LearnerConfig, random_batch};
use genepi_policy::{NetworkConfig, Sharing};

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
