//! The end-of-run summary of `genepi train` and `genepi launch`: the stop reason, each milestone's time
//! and learner steps, the last driving test and round, and where the policy is.

use genepi_learner::summary::Summary;
use genepi_proto::Milestone;
use std::fmt::Write as _;
use std::path::Path;

/// What a finished run reached, and how to serve and test its policy (what `train` and `launch` print
/// at the end).
pub fn text(out: &Path, summary: &Summary) -> String {
    let mut t = String::new();
    // Writing into a String cannot fail: the results are dropped.
    let opt = |x: Option<f64>| x.map_or("not reached".into(), |v| format!("{v:.1} s"));
    let steps = |x: Option<u64>| x.map_or(String::new(), |v| format!(" ({v} learner steps)"));
    let _ = writeln!(t, "run folder: {}", out.display());
    let _ = writeln!(t, "stopped by: {}", summary.stopped_by.map_or("(still running)", |r| r.name()));
    let _ = writeln!(t, "convergence: {}{}", opt(summary.time_to_convergence_s), steps(summary.steps_to_convergence));
    let _ = writeln!(
        t,
        "discrimination: {}{}",
        opt(summary.time_to_discrimination_s),
        steps(summary.steps_to_discrimination)
    );
    let _ =
        writeln!(t, "qualification: {}{}", opt(summary.time_to_qualification_s), steps(summary.steps_to_qualification));
    if let (Some(b), Some(v)) = (summary.last_probe_braked_share, summary.last_probe_violation_share) {
        let _ = writeln!(
            t,
            "last driving test: {:.2} % of dangerous probes braked, {:.2} % monotonicity violations{}",
            100.0 * b,
            100.0 * v,
            summary.last_drive_collisions.map_or(String::new(), |c| format!(", {c} closed-loop collisions"))
        );
    }
    let _ = writeln!(
        t,
        "learner steps {}, agent decisions {}, {:.1} s; last round: mean {:.3}, worst {:.3}",
        summary.learner_steps,
        summary.decisions,
        summary.wall_time_s,
        summary.last_mean_score.unwrap_or(f32::NAN),
        summary.last_worst_score.unwrap_or(f32::NAN)
    );
    if let Some(share) = summary.envelope_share {
        let _ = writeln!(t, "the safety envelope lowered {:.2} % of the training actions", 100.0 * share);
    }
    let reached = summary.furthest();
    let policy = out.join("policy.safetensors");
    let _ = match reached {
        Some(m) => writeln!(t, "\npolicy.safetensors holds the {m} policy: {}", policy.display()),
        None => writeln!(t, "\nno milestone reached: policy.safetensors holds the final weights: {}", policy.display()),
    };
    if reached != Some(Milestone::Qualified) {
        let _ = writeln!(t, "(not qualified: it has not passed the driving test; see docs/DRIVING.md)");
    }
    let _ = writeln!(t, "serve it to any gRPC client:  genepi serve --checkpoint {}", policy.display());
    let _ = writeln!(t, "take its driving test:        genepi drive-test --checkpoint {}", policy.display());
    t
}
