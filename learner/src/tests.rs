//! Behaviour of the learner step on fixed batches.

use crate::{Learner, LearnerConfig};
use genepi_policy::{NetworkConfig, Sharing};
use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A batch whose one-step reward peaks at action 0.5: `r = 1 − |u − 0.5|`, terminal.
fn batch(n: usize, seed: u64) -> Transitions {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut t = Transitions::with_capacity(11, 1, n);
    for _ in 0..n {
        let o: Vec<f32> = (0..11).map(|_| rng.random_range(0.0..1.5)).collect();
        let u: f32 = rng.random_range(-1.0..1.0);
        t.push(TransitionRef {
            observation: &o,
            action: &[u],
            reward: 1.0 - (u - 0.5).abs(),
            discount: 0.0,
            next_observation: &o,
            agent_id: 0,
            policy_version: 0,
        })
        .unwrap();
    }
    t
}

fn learner(cfg: LearnerConfig) -> Learner {
    Learner::new(cfg, NetworkConfig::default(), Sharing::Shared, 1, 3).unwrap()
}

fn flat(l: &Learner, prefix: &str, target: bool) -> Vec<f32> {
    let p = &l.policies()[0];
    let params = if target { &p.target.params } else { &p.online.params };
    params
        .with_prefix(prefix)
        .flat_map(|(_, v)| v.as_tensor().flatten_all().unwrap().to_vec1::<f32>().unwrap())
        .collect()
}

#[test]
fn critic_and_actor_losses_fall_on_a_fixed_batch() {
    let b = batch(64, 1);
    let mut l = learner(LearnerConfig::default());
    let first = l.step(0, &b, None).unwrap();
    let mut last = first.clone();
    for _ in 0..200 {
        last = l.step(0, &b, None).unwrap();
    }
    assert!(last.critic_loss < 0.5 * first.critic_loss, "critic {} → {}", first.critic_loss, last.critic_loss);
    assert!(last.actor_loss < first.actor_loss - 0.3, "actor {} → {}", first.actor_loss, last.actor_loss);
    // The actor moved towards the best action 0.5.
    let set = l.policy_set().unwrap();
    let mut u = vec![0.0; 64];
    set.act(&b.observation, &[0; 64], &mut u).unwrap();
    let mean = u.iter().sum::<f32>() / 64.0;
    assert!((mean - 0.5).abs() < 0.2, "mean action {mean}");
}

#[test]
fn clipping_bounds_the_gradient_norm() {
    let b = batch(64, 2);
    // Adam's first moment after one step is (1 − β1)·g, with g the clipped gradient.
    let mut l = learner(LearnerConfig { max_grad_norm: 1e-3, ..Default::default() });
    let m = l.step(0, &b, None).unwrap();
    assert!(m.critic_grad_norm > 1e-2 && m.actor_grad_norm > 1e-3, "clipping must be active: {m:?}");
    let moment_norm = |l: &Learner, critic: bool| {
        let p = &l.policies()[0];
        let opt = if critic { &p.critic_opt } else { &p.actor_opt };
        opt.m.iter().flatten().map(|&x| (x as f64).powi(2)).sum::<f64>().sqrt()
    };
    for critic in [true, false] {
        let clipped = moment_norm(&l, critic) / 0.1;
        assert!((clipped - 1e-3).abs() < 1e-6, "clipped norm {clipped}");
    }
    // Unclipped, the moment carries the full norm.
    let mut l = learner(LearnerConfig { max_grad_norm: 1e9, ..Default::default() });
    let m = l.step(0, &b, None).unwrap();
    let full = moment_norm(&l, true) / 0.1;
    assert!((full - m.critic_grad_norm as f64).abs() < 1e-3 * full, "{full} vs {}", m.critic_grad_norm);
}

#[test]
fn targets_change_only_at_the_copy_period() {
    let b = batch(64, 3);
    let mut l = learner(LearnerConfig { target_update_period: 3, ..Default::default() });
    let initial = flat(&l, "critic.", true);
    assert_eq!(initial, flat(&l, "critic.", false), "targets start as copies");
    for step in 1..=7u64 {
        let before = flat(&l, "", true);
        l.step(0, &b, None).unwrap();
        let after = flat(&l, "", true);
        if step % 3 == 0 {
            assert_ne!(before, after, "step {step} copies");
            assert_eq!(after, flat(&l, "", false), "step {step}: target = online");
        } else {
            assert_eq!(before, after, "step {step} leaves the targets alone");
        }
    }
}

#[test]
fn individual_sharing_goes_round_robin_over_one_policy_per_agent() {
    let b = batch(16, 4);
    let mut l = Learner::new(LearnerConfig::default(), NetworkConfig::default(), Sharing::Individual, 3, 1).unwrap();
    assert_eq!(l.policies().len(), 3);
    let mut seen = Vec::new();
    for _ in 0..6 {
        let k = l.next_policy();
        seen.push(l.step(k, &b, None).unwrap().policy);
    }
    assert_eq!(seen, vec![0, 1, 2, 0, 1, 2]);
    assert!(l.policies().iter().all(|p| p.steps == 2));
    assert_eq!(l.config().learning_rate_for(Sharing::Individual), 3e-4);
    // Different seeds per agent: the three start apart.
    let set = l.policy_set().unwrap();
    assert_eq!(set.len(), 3);
    assert!(l.step(3, &b, None).is_err(), "no policy 3");
}

#[test]
fn bad_batches_are_refused() {
    let mut l = learner(LearnerConfig::default());
    assert!(l.step(0, &Transitions::with_capacity(11, 1, 0), None).is_err());
    let mut wrong = batch(4, 5);
    wrong.observation_dim = 10;
    assert!(l.step(0, &wrong, None).is_err());
    assert!(l.step(0, &batch(4, 5), Some(&[1.0; 3])).is_err());
    assert_eq!(l.steps(), 0);
}

/// ‖a − b‖ / ‖b‖ over one parameter's gradient (0 when both are zero).
fn relative_error(a: &[f32], b: &[f32]) -> f64 {
    let diff: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum::<f64>().sqrt();
    let norm: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum::<f64>().sqrt();
    if norm == 0.0 { diff } else { diff / norm }
}

#[test]
fn the_fused_step_has_autograds_gradients_and_losses() {
    let prior = Some(crate::MonotonicityConfig::default());
    // Random road-shaped batches (some terminal), with and without importance weights and the
    // monotonicity prior, small and odd-sized networks as well as the default.
    let small = NetworkConfig { hidden: 33, layers: 3, atoms: 11, ..NetworkConfig::default() };
    let paper = NetworkConfig { monotone_inputs: vec![], ..NetworkConfig::default() };
    let cases = [
        (NetworkConfig::default(), 64, false, None),
        (paper, 64, true, None),
        (NetworkConfig::default(), 37, true, prior.clone()),
        (small.clone(), 5, true, None),
        (NetworkConfig { layers: 1, ..small }, 8, false, prior),
    ];
    for (case, (net, rows, weighted, monotonicity)) in cases.into_iter().enumerate() {
        let cfg = LearnerConfig { monotonicity, ..LearnerConfig::default() };
        let mut l = Learner::new(cfg, net, Sharing::Shared, 1, 11 + case as u64).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(case as u64);
        let b = crate::random_batch(rows, case as u64);
        let weights: Vec<f32> = (0..rows).map(|_| rng.random_range(0.1..1.0)).collect();
        // A few steps first, so that the targets differ from the online networks.
        for _ in 0..3 {
            l.step(0, &b, None).unwrap();
        }
        let [(ra, rc, rl), (fa, fc, fl)] = l.gradients_both_ways(0, &b, weighted.then_some(&weights)).unwrap();
        for (which, r, f) in [("actor", &ra, &fa), ("critic", &rc, &fc)] {
            assert_eq!(r.len(), f.len());
            for (k, (r, f)) in r.iter().zip(f).enumerate() {
                let e = relative_error(f, r);
                assert!(e <= 1e-5, "case {case}: {which} parameter {k}: relative error {e:e}");
            }
        }
        for (what, r, f) in
            [("critic", rl.critic, fl.critic), ("actor", rl.actor, fl.actor), ("q", rl.q_mean, fl.q_mean)]
        {
            assert!((r - f).abs() <= 1e-5 * r.abs().max(1.0), "case {case}: {what} loss {f} vs {r}");
        }
    }
}

#[test]
fn training_keeps_the_monotone_actors_signs() {
    for fused in [true, false] {
        let mut l = learner(LearnerConfig { fused, ..LearnerConfig::default() });
        let b = crate::random_batch(64, 3);
        for _ in 0..30 {
            l.step(0, &b, None).unwrap();
        }
        // Reading the published set back checks every constrained weight's sign.
        let set = l.policy_set().unwrap();
        let back = genepi_policy::PolicySet::from_bytes(&set.to_bytes().unwrap(), &candle_core::Device::Cpu);
        assert!(back.is_ok(), "fused {fused}: {:?}", back.err());
        // And some weights did reach the boundary, so the projection was needed.
        let w = flat(&l, "actor.l2.weight", false);
        assert!(w.contains(&0.0), "no weight was clamped");
    }
}

#[test]
fn fused_and_autograd_steps_train_the_same_weights() {
    let run = |fused: bool| {
        let mut l = learner(LearnerConfig { fused, ..LearnerConfig::default() });
        let b = batch(64, 5);
        let m: Vec<_> = (0..20).map(|_| l.step(0, &b, None).unwrap()).collect();
        (flat(&l, "actor.", false), flat(&l, "critic.", false), m)
    };
    let (fa, fc, fm) = run(true);
    let (ra, rc, rm) = run(false);
    assert!(relative_error(&fa, &ra) < 1e-4 && relative_error(&fc, &rc) < 1e-4);
    let (f, r) = (fm.last().unwrap(), rm.last().unwrap());
    assert!((f.critic_loss - r.critic_loss).abs() < 1e-3 * r.critic_loss.abs().max(1.0));
    assert!(relative_error(&f.sample_loss, &r.sample_loss) < 1e-3);
}

#[test]
fn two_threads_give_the_same_step_as_one() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| {
            let prior = Some(crate::MonotonicityConfig::default());
            let mut l =
                learner(LearnerConfig { threads: Some(threads), monotonicity: prior, ..LearnerConfig::default() });
            let b = crate::random_batch(64, 9);
            let m: Vec<_> = (0..5).map(|_| l.step(0, &b, None).unwrap()).collect();
            (flat(&l, "", false), m)
        })
    };
    // The halves read the same pre-step parameters and write disjoint buffers: bit for bit the same.
    assert_eq!(run(1), run(2));
}
