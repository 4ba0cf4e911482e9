//! The seeded learning test: a short lockstep run must turn a failing policy into a passing one.

use genepi::config::Config;
use genepi::train::lockstep;
use genepi_actor::Evaluator;
use genepi_policy::PolicySet;

/// 3 agents on a 600 m road: small enough for CI.
fn config() -> Config {
    let mut cfg = Config::default();
    cfg.run.agents = 3;
    cfg.run.seed = 8;
    cfg.road.length_m = 600.0;
    cfg
}

#[test]
fn training_turns_a_failing_policy_into_a_passing_one() {
    let cfg = config();
    let eval = Evaluator::new(cfg.eval.clone(), cfg.segment(), cfg.run.agents, 100).unwrap();
    let untrained = lockstep(&cfg, 0).unwrap();
    let before = eval.round(&untrained).unwrap();
    assert!(!before.passed, "the untrained policy must fail: {before:?}");
    let trained = lockstep(&cfg, 800).unwrap();
    let after = eval.round(&trained).unwrap();
    assert!(after.passed, "the trained policy must pass: {after:?}");
    assert!(after.mean_score > before.mean_score + 0.1, "{before:?} → {after:?}");
    assert_eq!(trained.learner_step, 800);
}

#[test]
fn lockstep_training_is_reproducible_from_the_seed() {
    let cfg = config();
    let a = lockstep(&cfg, 30).unwrap().to_bytes().unwrap();
    let b = lockstep(&cfg, 30).unwrap().to_bytes().unwrap();
    assert!(a == b, "same seed, same weights");
    let mut other = cfg.clone();
    other.run.seed = 9;
    let c = lockstep(&other, 30).unwrap().to_bytes().unwrap();
    assert!(a != c, "another seed, other weights");
    assert!(PolicySet::from_bytes(&a, &candle_core::Device::Cpu).is_ok());
}
