//! The scenarios of `genepi eval` and the cells of its ring table; the episodes and readings it prints
//! are `genepi_qualify::readings`.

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

/// The columns of a ring reading ([`ring_cells`]), after whatever names the driver.
pub const RING_COLUMNS: [&str; 7] =
    ["mean speed m/s", "flow veh/h", "speed spread m/s", "min speed m/s", "wave", "wave speed km/h", "collisions"];

/// A ring reading as table cells, in [`RING_COLUMNS`]' order.
pub fn ring_cells(w: &genepi_traffic::WaveReport) -> [String; 7] {
    [
        format!("{:.2}", w.mean_speed),
        format!("{:.0}", w.flow_per_h),
        format!("{:.2}", w.speed_spread),
        format!("{:.2}", w.min_speed),
        w.verdict().to_owned(),
        crate::table::opt(w.wave_speed_km_h, 1),
        w.collisions.to_string(),
    ]
}
