//! The seeded learning test: a short lockstep run must turn a failing policy into a passing one.

use genepi_policy::PolicySet;
use genepi_qualify::Evaluator;
use genepi_run::config::Config;
use genepi_run::{lockstep, lockstep_until};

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
    // Evaluated every 250 steps until a round passes. The seeded trajectory is the same on every run
    // of one machine but not across machines (AVX-512 and AVX2 matrix kernels sum in other orders):
    // this seed passed at 1,000 steps on the AMD machines and needed 2,000 on an Intel one with
    // AVX-512, so the test asks for a pass within a budget rather than at one step count.
    let mut rounds = Vec::new();
    let (steps, _) = lockstep_until(&cfg, MAX_STEPS, 250, |step, set| {
        let r = eval.round(set)?;
        let passed = r.passed;
        rounds.push((step, r));
        Ok(passed)
    })
    .unwrap();
    let (_, after) = rounds.last().unwrap();
    assert!(after.passed, "no round passed within {MAX_STEPS} steps: {rounds:?}");
    assert!(after.mean_score > before.mean_score + 0.1, "{before:?} → {after:?}");
    assert!(steps <= MAX_STEPS && steps.is_multiple_of(250), "{steps}");
}

/// The learning test's budget (its seed passed at 1,000 to 2,000 steps on the machines measured).
const MAX_STEPS: u64 = 4000;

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

/// Share of the driving test's dangerous probes (closing with ER > 2δ) that `set`'s raw policy (without
/// the safety envelope, which brakes in every one of them) answers by braking.
fn braked_share(cfg: &Config, set: &PolicySet) -> f32 {
    let mut raw = set.clone();
    raw.set_envelope(false);
    let mut driver = genepi_actor::PolicyDriver::new(&raw);
    let probes =
        genepi_qualify::drive_test::probes(&cfg.drive_test, &cfg.road, cfg.observation.layout, &mut driver).unwrap();
    assert!(probes.dangerous > 1000);
    probes.braked_share
}

#[test]
fn training_with_events_brakes_where_training_without_them_does_not() {
    // The same seeded run twice, with the training events (the default) and on the paper's plain road
    // (measured: 100 % braked with events, 2.6 % without, after 800 lockstep steps).
    let with = config();
    let mut without = config();
    without.traffic.events = genepi_sim::EventsConfig::off();
    let steps = 800;
    let a = braked_share(&with, &lockstep(&with, steps).unwrap());
    let b = braked_share(&without, &lockstep(&without, steps).unwrap());
    assert!(a > b + 0.05, "with events {a:.3}, without {b:.3}");
    assert!(a > 0.9, "with events {a:.3}");
}
