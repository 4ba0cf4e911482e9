//! Simulator throughput: vehicle-decisions per second on one core (one decision = its physics
//! sub-steps, collision checks, observation and reward), with every vehicle on the road and the
//! actions given.
//!
//! `cargo bench -p genepi-benches --bench segment`

use criterion::{BatchSize, Criterion, Throughput, criterion_group, criterion_main};
use genepi_sim::{Segment, SegmentConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::hint::black_box;

const STEPS: usize = 200;

/// A segment with all `n` vehicles on a road long enough to hold them, `STEPS` action vectors, and
/// the agent-decisions those steps make.
fn warm(n: usize) -> (Segment, Vec<Vec<f32>>, u64) {
    let mut c = SegmentConfig::with_vehicles(n);
    c.road.length_m = 40_000.0;
    // Equal entry speeds, so that the warm-up with zero actions fills the road without a collision.
    c.traffic.initial_speed = genepi_sim::Dist::fixed(32.0);
    let mut seg = Segment::new(c, 7).unwrap();
    let zero = vec![0.0; n];
    while seg.active().len() < n {
        seg.step(&zero).unwrap();
    }
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let actions: Vec<Vec<f32>> = (0..STEPS).map(|_| (0..n).map(|_| rng.random_range(-0.05..0.05)).collect()).collect();
    let mut probe = seg.clone();
    let decisions: u64 = actions.iter().map(|a| probe.step(a).unwrap().acted as u64).sum();
    (seg, actions, decisions)
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("segment_step");
    for n in [10usize, 100] {
        let (seg, actions, decisions) = warm(n);
        g.throughput(Throughput::Elements(decisions));
        g.bench_function(format!("{n}_vehicles"), |b| {
            b.iter_batched_ref(
                || seg.clone(),
                |s| {
                    for a in &actions {
                        black_box(s.step(a).unwrap());
                    }
                },
                BatchSize::SmallInput,
            )
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
