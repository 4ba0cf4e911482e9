//! The measurements against what IDM's parameters imply (Treiber & Kesting 2013, ch. 15 and 16).

use crate::diagram::{DiagramConfig, fundamental_diagram};
use crate::platoon::{StringConfig, string_stability};
use crate::theory::{
    amplification, idm_accel, idm_capacity, idm_equilibrium_at_density, idm_equilibrium_gap, partials, string_criterion,
};
use crate::wave::{WaveConfig, ring_wave};
use genepi_actor::IdmDriver;
use genepi_sim::{Dist, Idm, MotivationConfig, RoadConfig};

/// Every driver wants the speed limit and accepts δ = 1.5: a homogeneous IDM population.
fn homogeneous() -> MotivationConfig {
    MotivationConfig { desired_speed_factor: Dist::fixed(1.0), risk_threshold: Dist::fixed(1.5) }
}

/// String stable at every density (the criterion is positive from 5 to 30 m/s).
fn stable_idm() -> Idm {
    Idm { max_acceleration: 2.0, comfortable_deceleration: 1.5, time_headway_s: 1.5, ..Idm::default() }
}

/// String unstable at city speeds: a sluggish driver (a = 0.3 m/s²) who keeps a 1 s headway and brakes
/// at 3 m/s².
fn unstable_idm() -> Idm {
    Idm { max_acceleration: 0.3, comfortable_deceleration: 3.0, time_headway_s: 1.0, ..Idm::default() }
}

fn driver(idm: Idm, road: &RoadConfig) -> IdmDriver {
    IdmDriver { idm, max_acceleration: road.max_acceleration }
}

fn platoon_at(base_speed: f32, frequency_hz: f32) -> StringConfig {
    StringConfig {
        followers: 8,
        base_speed,
        warmup_s: 200.0,
        settle_s: 150.0,
        amplitudes: vec![2.0],
        frequencies_hz: vec![frequency_hz],
        ..StringConfig::default()
    }
}

#[test]
fn the_string_measure_tells_stable_from_unstable_idm() {
    let road = RoadConfig::default();
    let v0 = road.speed_limit as f64;
    let (base, f) = (10.0, 0.02);
    for (idm, stable) in [(stable_idm(), true), (unstable_idm(), false)] {
        // What theory says of these parameters at this speed and frequency.
        let p = partials(idm_accel(&idm, v0), idm_equilibrium_gap(&idm, v0, base as f64), base as f64);
        assert_eq!(string_criterion(p) >= 0.0, stable, "{idm:?}");
        let gain = amplification(p, std::f64::consts::TAU * f as f64);
        assert_eq!(gain <= 1.0, stable, "{idm:?}: {gain}");
        // What the platoon measures.
        let cell = &string_stability(&mut driver(idm.clone(), &road), &road, &homogeneous(), &platoon_at(base, f), 3)
            .unwrap()[0];
        assert_eq!(cell.stable, stable, "{idm:?}: {cell:?}");
        assert_eq!(cell.collisions, 0);
        if stable {
            assert!(cell.head_to_tail < 1.0 && cell.max_ratio < 1.0, "{cell:?}");
        } else {
            assert!(cell.head_to_tail > 1.2, "amplified down the platoon: {cell:?}");
        }
    }
}

#[test]
fn idm_capacity_matches_its_parameters() {
    let road = RoadConfig::default();
    let (v0, len) = (road.speed_limit as f64, road.vehicle_length_m as f64);
    let idm = stable_idm();
    let theory = idm_capacity(&idm, v0, len);
    let kc = theory.density_per_km as f32;
    let cfg = DiagramConfig {
        length_m: 1000.0,
        densities_per_km: vec![0.5 * kc, 0.9 * kc, kc, 1.1 * kc, 2.5 * kc],
        warmup_s: 200.0,
        measure_s: 100.0,
        ..DiagramConfig::default()
    };
    let d = fundamental_diagram(&mut driver(idm.clone(), &road), &road, &homogeneous(), &cfg, 5).unwrap();
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    assert!(rel(d.capacity_per_h as f64, theory.flow_per_h) < 0.03, "{} vs {theory:?}", d.capacity_per_h);
    for p in &d.points {
        let e = idm_equilibrium_at_density(&idm, v0, len, p.density_per_km as f64);
        assert!(rel(p.flow_per_h as f64, e.flow_per_h) < 0.03, "{p:?} vs {e:?}");
        assert_eq!(p.collisions, 0);
    }
}

#[test]
fn a_wave_forms_on_an_unstable_ring_and_travels_upstream() {
    let road = RoadConfig::default();
    let cfg = WaveConfig { duration_s: 900.0, measure_s: 300.0, ..WaveConfig::sugiyama() };
    let unstable = ring_wave(&mut driver(unstable_idm(), &road), &road, &homogeneous(), &cfg, 2).unwrap();
    let brief = |w: &crate::WaveReport| {
        format!(
            "spread {} min {} mean {} speed {:?} collisions {}",
            w.speed_spread, w.min_speed, w.mean_speed, w.wave_speed_km_h, w.collisions
        )
    };
    assert!(unstable.wave_forms, "{}", brief(&unstable));
    let c = unstable.wave_speed_km_h.unwrap();
    assert!((-40.0..-2.0).contains(&c), "{c} km/h");
    assert!(unstable.stop_and_go && !unstable.gridlock && unstable.collisions == 0, "{}", brief(&unstable));
    assert_eq!(unstable.samples.len(), 22 * 900);
    let stable = ring_wave(&mut driver(stable_idm(), &road), &road, &homogeneous(), &cfg, 2).unwrap();
    assert!(!stable.wave_forms && stable.wave_speed_km_h.is_none() && !stable.gridlock, "{}", brief(&stable));
}

#[test]
fn a_lane_recording_reads_what_the_measurement_alone_reads_for_every_driver() {
    use crate::lanes::{LaneExperiment, LaneReading, lane_csv, record};
    let road = RoadConfig::default();
    let wave = WaveConfig { duration_s: 60.0, measure_s: 30.0, ..WaveConfig::sugiyama() };
    let (mut a, mut b) = (driver(stable_idm(), &road), driver(unstable_idm(), &road));
    let drivers: Vec<(&str, &mut dyn genepi_actor::Driver)> = vec![("stable", &mut a), ("unstable", &mut b)];
    let runs = record(drivers, &road, &homogeneous(), &LaneExperiment::Ring(wave.clone()), 3).unwrap();
    assert_eq!(runs.iter().map(|r| r.driver.as_str()).collect::<Vec<_>>(), ["stable", "unstable"]);
    for (run, idm) in runs.iter().zip([stable_idm(), unstable_idm()]) {
        let alone = ring_wave(&mut driver(idm, &road), &road, &homogeneous(), &wave, 3).unwrap();
        assert_eq!(run.reading, LaneReading::Ring(alone), "{}: recording changes nothing", run.driver);
        let decisions = (60.0 / road.decision_interval_s).round() as usize;
        assert_eq!(run.samples.len(), 22 * decisions, "{}: every vehicle at every decision", run.driver);
    }
    let json = serde_json::to_value(&runs).unwrap();
    assert_eq!(json[1]["driver"], "unstable");
    assert!(json[1]["ring"]["mean_speed"].is_number() && json[1].get("samples").is_none(), "{json}");
    let mut csv = Vec::new();
    lane_csv(&runs, &mut csv).unwrap();
    assert_eq!(
        String::from_utf8(csv).unwrap().lines().count(),
        1 + runs.iter().map(|r| r.samples.len()).sum::<usize>()
    );
    // A platoon without a disturbance has nothing to read.
    let platoon = StringConfig::default().platoon(0.0, 0.1);
    let undisturbed = genepi_sim::PlatoonConfig { disturbance: None, ..platoon };
    let experiment = LaneExperiment::Platoon { platoon: undisturbed, settle_s: 10.0 };
    let e = record(vec![("stable", &mut a)], &road, &homogeneous(), &experiment, 3).unwrap_err();
    assert!(e.to_string().contains("platoon.disturbance"), "{e}");
}
