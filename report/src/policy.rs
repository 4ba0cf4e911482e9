//! What `genepi export` says of the model it wrote: its input and output, the policy it holds, and what
//! the graph leaves out.

use genepi_policy::{PolicySet, TrainingInfo};
use std::fmt::Write as _;
use std::path::Path;

/// The lines for an ONNX file of `bytes` bytes at `onnx` holding `set`'s actor of `agent`, trained with
/// `training`.
pub fn exported(onnx: &Path, bytes: usize, set: &PolicySet, agent: usize, training: &TrainingInfo) -> String {
    let mut t = String::new();
    // Writing into a String cannot fail: the results are dropped.
    let _ = writeln!(
        t,
        "wrote {} ({} bytes): policy version {}, {} sharing, agent {}; input `{}` [batch, {}], output `{}` [batch, 1] in m/s² (max {} m/s²)",
        onnx.display(),
        bytes,
        set.version,
        set.sharing(),
        agent,
        genepi_policy::onnx::INPUT,
        set.config().observation_dim,
        genepi_policy::onnx::OUTPUT,
        training.max_acceleration
    );
    let _ = writeln!(
        t,
        "observation layout {} ({})",
        set.layout(),
        if set.config().monotone() { "monotone actor" } else { "D2RL actor" }
    );
    if let Some(e) = set.envelope() {
        let _ = writeln!(
            t,
            "note: the policy drives with the safety envelope (leader braking {} m/s², standstill margin {} m), which needs \
             the physical gap and speeds: the ONNX graph leaves it out; apply acceleration = min(acceleration, a_safe) \
             as docs/DRIVING.md gives it (Policy.Act and genepi.load_policy(...).act_states apply it)",
            e.leader_deceleration, e.margin_m
        );
    }
    t
}
