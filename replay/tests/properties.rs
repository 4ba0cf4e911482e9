//! Properties of a table over random configurations and random sequences of calls (proptest): items
//! are accounted for (inserted = size + removed), the sampler's probabilities are finite and sum to 1,
//! and a valid rate limiter never deadlocks a writer and a reader that wait for each other.

use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use genepi_replay::{RateLimiterConfig, SampledBatch, SamplerConfig, Table, TableConfig};
use proptest::prelude::*;
use std::time::Duration;

fn batch(first: usize, n: usize) -> Transitions {
    let mut t = Transitions::with_capacity(2, 1, n);
    for k in first..first + n {
        let f = k as f32;
        t.push(TransitionRef {
            observation: &[f, 0.5],
            action: &[0.1],
            reward: 1.0,
            discount: 0.85,
            next_observation: &[f, 1.0],
            agent_id: k as u32,
            policy_version: 0,
        })
        .unwrap();
    }
    t
}

#[derive(Debug, Clone)]
enum Op {
    Insert(usize),
    Sample(usize),
    /// New priorities for the items sampled last, some of them 0.
    Prioritise(Vec<f64>),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        (1usize..40).prop_map(Op::Insert),
        (1usize..20).prop_map(Op::Sample),
        prop::collection::vec(prop_oneof![Just(0.0), 0.0f64..100.0], 1..20).prop_map(Op::Prioritise),
    ]
}

fn table_config() -> impl Strategy<Value = TableConfig> {
    (1usize..60, any::<bool>(), prop::option::of(1u32..4), 0.0f64..2.0, 0.0f64..1.0).prop_map(
        |(capacity, prioritized, max_times_sampled, alpha, beta)| TableConfig {
            name: "p".into(),
            capacity,
            observation_dim: 2,
            action_dim: 1,
            sampler: if prioritized { SamplerConfig::Prioritized { alpha, beta } } else { SamplerConfig::Uniform },
            max_times_sampled,
            rate_limiter: RateLimiterConfig::min_size(1),
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, .. ProptestConfig::default() })]

    #[test]
    fn items_are_accounted_for_and_probabilities_sum_to_one(cfg in table_config(), ops in prop::collection::vec(op(), 1..60), seed in any::<u64>()) {
        let t = Table::new(cfg.clone(), seed).unwrap();
        let mut next = 0;
        let mut last_keys: Vec<u64> = Vec::new();
        let mut out = SampledBatch::default();
        for op in ops {
            match op {
                Op::Insert(n) => {
                    t.insert(&batch(next, n), Some(Duration::ZERO)).unwrap();
                    next += n;
                }
                Op::Sample(n) => {
                    if t.size() > 0 {
                        match t.sample_into(n, &mut out, Some(Duration::ZERO)) {
                            Ok(()) => {}
                            // Items sampled max_times_sampled times leave during the draw: the table can run dry.
                            Err(genepi_replay::Error::Timeout { .. }) if cfg.max_times_sampled.is_some() => continue,
                            Err(e) => return Err(TestCaseError::fail(e.to_string())),
                        }
                        prop_assert!(out.probabilities.iter().all(|p| p.is_finite() && *p > 0.0 && *p <= 1.0));
                        prop_assert!(out.weights.iter().all(|w| w.is_finite() && *w >= 0.0 && *w <= 1.0));
                        last_keys = out.keys.clone();
                    }
                }
                Op::Prioritise(p) => {
                    let k = p.len().min(last_keys.len());
                    let r = t.update_priorities(&last_keys[..k], &p[..k]);
                    prop_assert_eq!(r.is_ok(), matches!(cfg.sampler, SamplerConfig::Prioritized { .. }));
                }
            }
            let i = t.info();
            prop_assert_eq!(i.inserted, i.size as u64 + i.removed, "inserted = size + removed");
            prop_assert!(i.size <= cfg.capacity);
            let probs = t.item_probabilities();
            prop_assert_eq!(probs.len(), i.size);
            if !probs.is_empty() {
                prop_assert!(probs.iter().all(|(_, p)| p.is_finite() && *p >= 0.0));
                let sum: f64 = probs.iter().map(|(_, p)| p).sum();
                prop_assert!((sum - 1.0).abs() < 1e-9, "probabilities sum to {}", sum);
            }
        }
    }

    #[test]
    fn a_valid_limiter_never_deadlocks(
        min_size in 1u64..50,
        spi in 0.1f64..16.0,
        slack in 0.0f64..200.0,
        insert_batch in 1usize..32,
        sample_batch in 1usize..64,
        seed in any::<u64>(),
    ) {
        // The narrowest band whole-batch samples allow, plus some slack.
        let lim = RateLimiterConfig { min_size_to_sample: min_size, samples_per_insert: Some(spi), error_buffer: 0.5 * (spi + sample_batch as f64) + slack };
        let cfg = TableConfig { name: "l".into(), capacity: 200, observation_dim: 2, action_dim: 1, rate_limiter: lim, ..Default::default() };
        prop_assume!(cfg.validate().is_ok());
        let t = Table::new(cfg, seed).unwrap();
        let mut out = SampledBatch::default();
        let (mut next, mut pending) = (0usize, batch(0, insert_batch));
        let mut from = 0;
        for _ in 0..400 {
            // The writer moves whenever its limiter lets it; else the reader must be able to.
            let inserted_before = t.info().inserted;
            from = t.insert_some(&pending, from, Duration::ZERO).unwrap();
            if from == pending.len() {
                next += pending.len();
                pending = batch(next, insert_batch);
                from = 0;
            }
            let sampled = t.try_sample_into(sample_batch, &mut out, Duration::ZERO).unwrap();
            let wrote = t.info().inserted > inserted_before;
            prop_assert!(wrote || sampled, "writer and reader both blocked: {}", t.info().limiter.describe(t.size()));
        }
        prop_assert!(t.info().sampled > 0, "the reader got batches");
    }
}
