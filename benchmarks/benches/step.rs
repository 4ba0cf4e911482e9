//! Learner steps per second at batch 64 with the D2RL 4×256 networks: the fused step on one and on
//! two threads, and the reference step on candle's autograd.
//!
//! `cargo bench -p genepi-benches --bench step`

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use genepi_learner::{Learner, LearnerConfig, random_batch};
use genepi_policy::{NetworkConfig, Sharing};

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("learner");
    g.throughput(Throughput::Elements(1));
    let batch = random_batch(64, 1);
    for (name, fused, threads) in [
        ("fused_batch64_1thread", true, 1),
        ("fused_batch64_2threads", true, 2),
        ("autograd_batch64_1thread", false, 1),
    ] {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let cfg = LearnerConfig { fused, threads: Some(threads), ..LearnerConfig::default() };
        let mut learner = Learner::new(cfg, NetworkConfig::default(), Sharing::Shared, 10, 1).unwrap();
        g.bench_function(name, |b| b.iter(|| pool.install(|| learner.step(0, &batch, None).unwrap())));
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
