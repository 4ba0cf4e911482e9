//! Batches of transitions for the tests, and for the fuzz crate's seeds (`fuzz/seeds/main.rs` includes
//! this file: it cannot use the rest of the test fixtures).

use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;

/// `n` transitions of the road's sizes (11 observation floats, one action) from agents `first..first + n`,
/// each row's observation `0.01 × agent` so that rows can be told apart.
pub fn transitions(n: usize, first: usize) -> Transitions {
    let mut t = Transitions::with_capacity(11, 1, n);
    for k in first..first + n {
        let o = [k as f32 * 0.01; 11];
        t.push(TransitionRef {
            observation: &o,
            action: &[0.5],
            reward: 1.0,
            discount: 0.85,
            next_observation: &o,
            agent_id: k as u32,
            policy_version: 1,
        })
        .expect("rows of the batch's own sizes");
    }
    t
}
