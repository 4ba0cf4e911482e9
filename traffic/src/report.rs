//! Every measurement of one driver and population, from one plan.

use crate::diagram::{Diagram, DiagramConfig, fundamental_diagram};
use crate::error::Result;
use crate::human::{HumanConfig, HumanReport, distributions};
use crate::platoon::{StringCell, StringConfig, string_stability};
use crate::population::Population;
use crate::wave::{WaveConfig, WaveReport, ring_wave};
use genepi_actor::Driver;
use genepi_sim::SegmentConfig;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// What `genepi traffic` measures, and how (`[string]`, `[diagram]`, `[[waves]]`, `[human]` in TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrafficPlan {
    /// String stability.
    pub string: StringConfig,
    /// The fundamental diagram.
    pub diagram: DiagramConfig,
    /// Ring experiments (Sugiyama et al.'s ring, and its density on the training road's 2 km).
    pub waves: Vec<WaveConfig>,
    /// Headway, acceleration and jerk distributions.
    pub human: HumanConfig,
}

impl Default for TrafficPlan {
    fn default() -> Self {
        Self {
            string: StringConfig::default(),
            diagram: DiagramConfig::default(),
            waves: vec![WaveConfig::sugiyama(), WaveConfig::paper_road()],
            human: HumanConfig::default(),
        }
    }
}

impl TrafficPlan {
    /// A plan a few times smaller (fewer densities, disturbances and episodes, shorter runs), for a
    /// first look and the tests.
    pub fn quick() -> Self {
        let mut p = Self::default();
        p.string.amplitudes = vec![3.0];
        p.string.frequencies_hz = vec![0.02, 0.1];
        p.string.warmup_s = 100.0;
        p.string.settle_s = 80.0;
        p.diagram.densities_per_km = vec![10.0, 25.0, 40.0, 80.0];
        p.diagram.warmup_s = 120.0;
        p.diagram.measure_s = 60.0;
        p.waves = vec![WaveConfig { duration_s: 300.0, measure_s: 120.0, ..WaveConfig::sugiyama() }];
        p.human.episodes = 1;
        p.human.agents = 10;
        p
    }
}

/// One driver's readings for one population.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrafficReport {
    /// The driver (`policy v123`, `idm`).
    pub driver: String,
    /// The population.
    pub population: Population,
    /// String stability, one cell per disturbance.
    pub string: Vec<StringCell>,
    /// The fundamental diagram.
    pub diagram: Diagram,
    /// The ring experiments.
    pub waves: Vec<WaveReport>,
    /// The distributions.
    pub human: HumanReport,
    /// Seconds each measurement took: string, diagram, waves, human.
    pub seconds: [f32; 4],
}

/// Every measurement of `plan` with `driver` for `population` on `base`'s road (its kinematics, and its
/// training motivations for the population's draws).
pub fn measure(
    driver: &mut dyn Driver,
    base: &SegmentConfig,
    population: Population,
    plan: &TrafficPlan,
    seed: u64,
) -> Result<TrafficReport> {
    let motivation = population.motivation(&base.motivation);
    let road = &base.road;
    let clock = Instant::now();
    let string = string_stability(driver, road, &motivation, &plan.string, seed)?;
    let t1 = clock.elapsed().as_secs_f32();
    let diagram = fundamental_diagram(driver, road, &motivation, &plan.diagram, seed)?;
    let t2 = clock.elapsed().as_secs_f32();
    let waves = plan.waves.iter().map(|w| ring_wave(driver, road, &motivation, w, seed)).collect::<Result<_>>()?;
    let t3 = clock.elapsed().as_secs_f32();
    let mut human_base = base.clone();
    human_base.motivation = motivation;
    let human = distributions(driver, &human_base, &plan.human, seed)?;
    let t4 = clock.elapsed().as_secs_f32();
    Ok(TrafficReport {
        driver: driver.name(),
        population,
        string,
        diagram,
        waves,
        human,
        seconds: [t1, t2 - t1, t3 - t2, t4 - t3],
    })
}

/// [`measure`] for each driver and population of `populations`, in order: a driver that reads no δ
/// (IDM: no observation layout) on the first population only, since every population draws the same
/// v*. `each` sees every report as it is made.
pub fn measure_all(
    drivers: &mut [Box<dyn Driver + '_>],
    base: &SegmentConfig,
    populations: &[Population],
    plan: &TrafficPlan,
    seed: u64,
    mut each: impl FnMut(&TrafficReport),
) -> Result<Vec<TrafficReport>> {
    let mut reports = Vec::new();
    for driver in drivers {
        let populations =
            if driver.layout().is_none() { &populations[..populations.len().min(1)] } else { populations };
        for &population in populations {
            let r = measure(driver.as_mut(), base, population, plan, seed)?;
            each(&r);
            reports.push(r);
        }
    }
    Ok(reports)
}
