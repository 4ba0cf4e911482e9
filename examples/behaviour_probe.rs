//! Trains a small lockstep run and prints the accelerations of two probe drivers (sizing helper for
//! the policy-service test): `cargo run --release --example behaviour_probe -- AGENTS LENGTH STEPS`.

use genepi_policy::service::PolicyService;
use genepi_proto::pb;
use genepi_run::config::Config;
use genepi_run::lockstep;

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let mut cfg = Config::default();
    cfg.run.agents = a.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    cfg.road.length_m = a.get(2).and_then(|s| s.parse().ok()).unwrap_or(600.0);
    cfg.run.seed = std::env::var("SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(8);
    for steps in a.get(3).map_or(vec![800], |s| s.split(',').filter_map(|x| x.parse().ok()).collect()) {
        let set = lockstep(&cfg, steps)?;
        let svc = PolicyService::fixed(set);
        let d = |speed, leaders| pb::DriverState {
            speed,
            desired_speed: 36.0,
            risk_threshold: 1.5,
            zone_speeds: vec![],
            leaders,
            speed_limit: None,
        };
        let (acc, _) = svc
            .act(&[
                d(25.0, vec![]),
                d(30.0, vec![pb::Leader { gap: 40.0, speed: 20.0 }]),
                d(30.0, vec![pb::Leader { gap: 25.0, speed: 22.0 }]),
            ])
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        println!("{steps} steps: free {:.2}, closing {:.2}, following {:.2}", acc[0], acc[1], acc[2]);
    }
    Ok(())
}
