//! The tables of `genepi bench convergence`: the paper's Table 2 for this project, a row per agent count
//! and sharing with the runs' times and learner steps to each milestone.

use crate::table::Table;
use genepi_learner::summary::Summary;
use genepi_policy::Sharing;
use genepi_proto::Milestone;

/// One row of the convergence table: the runs of one agent count and sharing.
#[derive(Debug, Clone)]
pub struct Row {
    /// Agents of every run.
    pub agents: usize,
    /// Their sharing.
    pub sharing: Sharing,
    /// Their summaries, one per seed.
    pub runs: Vec<Summary>,
}

fn fmt_stat(mut xs: Vec<f64>, digits: usize) -> String {
    if xs.is_empty() {
        return "-".into();
    }
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let m = genepi_run::bench::median(&mut xs);
    format!("{m:.digits$} [{lo:.digits$}–{hi:.digits$}]")
}

impl Row {
    fn cells(&self) -> Vec<String> {
        let n = self.runs.len();
        let conv: Vec<&Summary> = self.runs.iter().filter(|s| s.converged).collect();
        let disc: Vec<&Summary> = self.runs.iter().filter(|s| s.time_to_discrimination_s.is_some()).collect();
        let qual: Vec<&Summary> = self.runs.iter().filter(|s| s.time_to_qualification_s.is_some()).collect();
        vec![
            self.agents.to_string(),
            self.sharing.to_string(),
            format!("{}/{n}", conv.len()),
            fmt_stat(conv.iter().filter_map(|s| s.time_to_convergence_s).collect(), 1),
            fmt_stat(conv.iter().filter_map(|s| s.steps_to_convergence.map(|v| v as f64)).collect(), 0),
            format!("{}/{n}", disc.len()),
            fmt_stat(disc.iter().filter_map(|s| s.time_to_discrimination_s).collect(), 1),
            fmt_stat(disc.iter().filter_map(|s| s.steps_to_discrimination.map(|v| v as f64)).collect(), 0),
            format!("{}/{n}", qual.len()),
            fmt_stat(qual.iter().filter_map(|s| s.time_to_qualification_s).collect(), 1),
            fmt_stat(qual.iter().filter_map(|s| s.steps_to_qualification.map(|v| v as f64)).collect(), 0),
            fmt_stat(self.runs.iter().filter_map(|s| s.last_probe_braked_share.map(|v| 100.0 * v as f64)).collect(), 1),
            fmt_stat(
                self.runs.iter().filter_map(|s| s.last_probe_violation_share.map(|v| 100.0 * v as f64)).collect(),
                1,
            ),
        ]
    }
}

const HEADER: [&str; 13] = [
    "agents",
    "sharing",
    Milestone::Converged.name(),
    "convergence s, median [min–max]",
    "learner steps",
    Milestone::Discriminated.name(),
    "discrimination s, median [min–max]",
    "learner steps",
    Milestone::Qualified.name(),
    "qualification s, median [min–max]",
    "learner steps",
    "last probes braked %",
    "last monotonicity violations %",
];

/// The convergence table of `rows`.
pub fn convergence_table(rows: &[Row]) -> Table {
    let mut t = Table::new(HEADER);
    for r in rows {
        t.row(r.cells());
    }
    t
}
