//! Finds how many lockstep learner steps a small seeded run needs to pass (a helper for sizing the CI
//! learning test): `cargo run --release --example lockstep_probe -- 3 600 200,400,800`.

use genepi_qualify::Evaluator;
use genepi_run::config::Config;
use genepi_run::lockstep;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let agents: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(3);
    let length: f32 = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(600.0);
    let steps: Vec<u64> =
        args.get(3).map_or(vec![200, 400, 800], |s| s.split(',').filter_map(|x| x.parse().ok()).collect());
    let mut cfg = Config::default();
    cfg.run.agents = agents;
    cfg.road.length_m = length;
    cfg.run.seed = std::env::var("SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    let eval = Evaluator::new(cfg.eval.clone(), cfg.segment(), agents, 100)?;
    for s in steps {
        let t = std::time::Instant::now();
        let set = lockstep(&cfg, s)?;
        let r = eval.round(&set)?;
        println!(
            "{s} steps ({:.1} s): mean {:.3} worst {:.3} collisions {} passed {}",
            t.elapsed().as_secs_f64(),
            r.mean_score,
            r.worst_score,
            r.collisions,
            r.passed
        );
    }
    Ok(())
}
