//! The seeded learning test: a short lockstep run must turn a failing policy into a passing one.

use genepi_policy::PolicySet;
use genepi_qualify::Evaluator;
use genepi_qualify::evaluator::RoundResult;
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

/// The seeded lockstep run of [`config`] that the tests below share (trained once per test binary):
/// evaluated every [`EVAL_EVERY`] steps until a round has passed and at least [`KEPT_AT`] steps are done.
struct Run {
    before: RoundResult,
    rounds: Vec<(u64, RoundResult)>,
    steps: u64,
    /// The policy set after [`KEPT_AT`] steps.
    kept: PolicySet,
}

/// The step whose policy set [`Run`] keeps for the braking test.
const KEPT_AT: u64 = 800;

/// Steps between the shared run's evaluation rounds.
const EVAL_EVERY: u64 = 250;

fn run() -> &'static Run {
    static RUN: std::sync::OnceLock<Run> = std::sync::OnceLock::new();
    RUN.get_or_init(|| {
        let cfg = config();
        let eval = Evaluator::new(cfg.eval.clone(), cfg.segment(), cfg.run.agents, 100).unwrap();
        let before = eval.round(&lockstep(&cfg, 0).unwrap()).unwrap();
        let mut rounds: Vec<(u64, RoundResult)> = Vec::new();
        let mut kept = None;
        // Handed every 50 steps (KEPT_AT and EVAL_EVERY are multiples), evaluated every EVAL_EVERY.
        let (steps, _) = lockstep_until(&cfg, MAX_STEPS, 50, |step, set| {
            if step == KEPT_AT {
                kept = Some(set.clone());
            }
            if !step.is_multiple_of(EVAL_EVERY) {
                return Ok(false);
            }
            rounds.push((step, eval.round(set)?));
            Ok(step >= KEPT_AT && rounds.iter().any(|(_, r)| r.passed))
        })
        .unwrap();
        Run { before, rounds, steps, kept: kept.expect("the run reaches KEPT_AT steps") }
    })
}

#[test]
fn training_turns_a_failing_policy_into_a_passing_one() {
    let Run { before, rounds, steps, .. } = run();
    assert!(!before.passed, "the untrained policy must fail: {before:?}");
    // Evaluated every 250 steps until a round passes. The seeded trajectory is the same on every run
    // of one machine but not across machines (AVX-512 and AVX2 matrix kernels sum in other orders):
    // this seed passed at 1,000 steps on the AMD machines and needed 2,000 on an Intel one with
    // AVX-512, so the test asks for a pass within a budget rather than at one step count.
    let Some((_, passed)) = rounds.iter().find(|(_, r)| r.passed) else {
        panic!("no round passed within {MAX_STEPS} steps: {rounds:?}")
    };
    assert!(passed.mean_score > before.mean_score + 0.1, "{before:?} → {passed:?}");
    assert!(*steps <= MAX_STEPS && steps.is_multiple_of(EVAL_EVERY), "{steps}");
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
    // The same seeded run twice, with the training events (the default: the shared run) and on the
    // paper's plain road. After 800 lockstep steps, measured 2026-12-22 on the 2-core Intel AVX-512
    // machine: 100 % braked with events, 90.5 % without (2.6 % without when this test was written, in
    // f92f997, with other defaults): a margin of 9.5 points against the 5 asked.
    let with = config();
    let mut without = config();
    without.traffic.events = genepi_sim::EventsConfig::off();
    let a = braked_share(&with, &run().kept);
    let b = braked_share(&without, &lockstep(&without, KEPT_AT).unwrap());
    assert!(a > b + 0.05, "with events {a:.3}, without {b:.3}");
    assert!(a > 0.9, "with events {a:.3}");
}
