//! The scenarios of `genepi eval`; the episodes and readings it prints are `genepi_qualify::readings`,
//! its tables and figures `genepi_report::episodes`.

use genepi_sim::Scenario;

/// A scenario of `genepi eval`: one of the road's, or a lane of the traffic measurements.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalScenario {
    /// A scenario of the training road ([`Scenario`]).
    Road(Scenario),
    /// A closed ring (`--agents` vehicles on `--ring-length` m; Sugiyama et al.'s 22 on 230 m by default).
    Ring,
    /// A scripted head with a speed disturbance and `--agents` followers.
    Platoon,
}

impl std::str::FromStr for EvalScenario {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "ring" => Ok(EvalScenario::Ring),
            "platoon" => Ok(EvalScenario::Platoon),
            _ => s.parse::<Scenario>().map(EvalScenario::Road).map_err(|e| format!("{e}, ring or platoon")),
        }
    }
}

impl std::fmt::Display for EvalScenario {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            EvalScenario::Road(s) => s.fmt(f),
            EvalScenario::Ring => f.write_str("ring"),
            EvalScenario::Platoon => f.write_str("platoon"),
        }
    }
}
