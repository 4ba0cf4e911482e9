//! The scalability report of a `genepi bench convergence` folder: the paper's Table 2 for this project
//! (minutes to convergence, `shared` against `individual`, with seconds and learner steps beside) and its
//! Figure 6 (the worst agent's evaluation score against wall-clock time).

use crate::figure::{self, Curve};
use crate::table::Table;
use genepi_run::bench::BenchRuns;
use std::path::{Path, PathBuf};

/// The median of `xs` (`genepi_run::bench::median`), none when empty.
fn median(mut xs: Vec<f64>) -> Option<f64> {
    (!xs.is_empty()).then(|| genepi_run::bench::median(&mut xs))
}

fn minutes(x: Option<f64>) -> String {
    x.map_or("-".into(), |s| format!("{:.2}", s / 60.0))
}

/// Table 2 of `runs`, and the same figures as CSV.
pub fn table2(runs: &BenchRuns) -> (Table, String) {
    // Table 2: minutes to convergence, paper style, with seconds and learner steps beside.
    let mut agents: Vec<usize> = runs.keys().map(|(_, n)| *n).collect();
    agents.sort_unstable();
    agents.dedup();
    let mut t = Table::new([
        "agents",
        "GENEPI (shared) min, median",
        "shared s [min–max]",
        "shared steps",
        "shared converged",
        "shared discrimination s",
        "decentralized (individual) min, median",
        "individual converged",
    ]);
    let mut csv = String::from(
        "agents,sharing,runs,converged,median_convergence_s,min_convergence_s,max_convergence_s,median_steps,median_discrimination_s,discriminated\n",
    );
    for &n in &agents {
        let mut cells = vec![n.to_string()];
        for sharing in ["shared", "individual"] {
            let Some(rs) = runs.get(&(sharing.to_string(), n)) else {
                if sharing == "shared" {
                    cells.extend(["-".into(), "-".into(), "-".into(), "-".into(), "-".into()]);
                } else {
                    cells.extend(["not run".into(), "-".into()]);
                }
                continue;
            };
            let conv: Vec<f64> = rs.iter().filter_map(|r| r.summary.time_to_convergence_s).collect();
            let steps: Vec<f64> = rs.iter().filter_map(|r| r.summary.steps_to_convergence.map(|v| v as f64)).collect();
            let disc: Vec<f64> = rs.iter().filter_map(|r| r.summary.time_to_discrimination_s).collect();
            let (lo, hi) = conv.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
            let m = median(conv.clone());
            let converged = format!("{}/{}", conv.len(), rs.len());
            let time = if conv.is_empty() { "no convergence".to_string() } else { minutes(m) };
            csv.push_str(&format!(
                "{n},{sharing},{},{},{},{},{},{},{},{}\n",
                rs.len(),
                conv.len(),
                m.map_or(String::new(), |v| format!("{v:.2}")),
                if conv.is_empty() { String::new() } else { format!("{lo:.2}") },
                if conv.is_empty() { String::new() } else { format!("{hi:.2}") },
                median(steps.clone()).map_or(String::new(), |v| format!("{v:.0}")),
                median(disc.clone()).map_or(String::new(), |v| format!("{v:.1}")),
                disc.len()
            ));
            if sharing == "shared" {
                cells.push(time);
                cells.push(if conv.is_empty() {
                    "-".into()
                } else {
                    format!("{:.1} [{lo:.1}–{hi:.1}]", m.unwrap_or(0.0))
                });
                cells.push(median(steps).map_or("-".into(), |v| format!("{v:.0}")));
                cells.push(converged);
                cells
                    .push(median(disc.clone()).map_or("-".into(), |v| format!("{v:.1} ({}/{})", disc.len(), rs.len())));
            } else {
                cells.push(time);
                cells.push(converged);
            }
        }
        t.row(cells);
    }
    (t, csv)
}

/// Figure 6 in `out` for each agent count with both sharings (`figure6-<n>agents.png`); the files
/// written.
pub fn figure6(out: &Path, runs: &BenchRuns) -> figure::Result<Vec<PathBuf>> {
    let mut agents: Vec<usize> = runs.keys().map(|(_, n)| *n).collect();
    agents.sort_unstable();
    agents.dedup();
    let mut written = Vec::new();
    // Figure 6, per agent count that has both sharings.
    for &n in &agents {
        let (Some(shared), Some(individual)) = (runs.get(&("shared".into(), n)), runs.get(&("individual".into(), n)))
        else {
            continue;
        };
        let mut curves = Vec::new();
        // One colour per seed; GENEPI solid, the individual baseline dashed.
        for (name, rs) in [("shared", shared), ("individual", individual)] {
            for (k, r) in rs.iter().enumerate() {
                curves.push(Curve {
                    label: format!("{name}, seed {}", r.summary.seed),
                    points: r.worst.clone(),
                    reference: None,
                    colour: figure::agent_colour(k),
                    dashed: name == "individual",
                });
            }
        }
        let path = out.join(format!("figure6-{n}agents.png"));
        figure::time_series(
            &path,
            &format!("{n} agents: worst agent's evaluation score, shared (GENEPI) vs individual"),
            "worst agent score",
            &curves,
        )?;
        written.push(path);
    }
    Ok(written)
}
