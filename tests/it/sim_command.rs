//! `genepi sim` end to end: metrics, CSV and plot from one seeded IDM episode.

use genepi_cli::commands::sim::{SimArgs, run};
use genepi_sim::Scenario;

#[test]
fn sim_writes_trajectories_and_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("traj.csv");
    let png = dir.path().join("ts.png");
    let args = SimArgs {
        scenario: Scenario::Idm,
        vehicles: Some(8),
        seed: 3,
        config: None,
        profile: None,
        csv: Some(csv.clone()),
        plot: Some(png.clone()),
    };
    run(&args).unwrap();
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next().unwrap(),
        "time_s,vehicle,x_m,speed_mps,acceleration_mps2,evaluated_risk,risk_threshold,desired_speed_mps,scripted"
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert!(rows.iter().all(|r| r.len() == 9));
    let agents: std::collections::BTreeSet<&str> = rows.iter().filter(|r| r[8].is_empty()).map(|r| r[1]).collect();
    assert_eq!(agents.len(), 8, "every agent drove");
    // Scripted vehicles of the training events are named by their family.
    let families = ["hard_braking", "stopped_vehicle", "slow_vehicle", "stop_and_go"];
    assert!(rows.iter().all(|r| r[8].is_empty() || families.contains(&r[8])));
    assert!(rows.iter().any(|r| !r[5].is_empty()), "followers have an evaluated risk");
    let png_bytes = std::fs::read(&png).unwrap();
    assert_eq!(&png_bytes[1..4], b"PNG");
}

#[test]
fn sim_refuses_a_bad_config_with_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad.toml");
    std::fs::write(&cfg, "[road]\nspeed_limit = -1.0\n").unwrap();
    let args = SimArgs {
        scenario: Scenario::Idm,
        vehicles: None,
        seed: 1,
        config: Some(cfg),
        profile: None,
        csv: None,
        plot: None,
    };
    let err = run(&args).unwrap_err().to_string();
    assert!(err.contains("road.speed_limit"), "{err}");
}
