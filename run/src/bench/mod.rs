//! The measurements behind `genepi bench` (docs/BENCHMARKS.md): learner step rates and FLOPs, the
//! machine's matmul peak, one actor's decision rate, the runs of the convergence benchmark and a bench
//! folder's runs read back ([`bench_runs`], for `genepi report`); the services' figures in [`services`].
//! The command line renders them as tables.

use crate::config::Config;
use crate::error::{Error, Result};
use genepi_actor::Actor;
use genepi_learner::metrics_csv::MetricsTable;
use genepi_learner::summary::Summary;
use genepi_learner::{Learner, LearnerConfig, random_batch};
use genepi_policy::{NetworkConfig, PolicySet, Sharing};
use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

pub mod services;

/// The median of `xs` (sorted in place; NaN when empty).
pub fn median(xs: &mut [f64]) -> f64 {
    xs.sort_by(|a, b| a.total_cmp(b));
    let n = xs.len();
    if n == 0 {
        f64::NAN
    } else if n % 2 == 1 {
        xs[n / 2]
    } else {
        0.5 * (xs[n / 2 - 1] + xs[n / 2])
    }
}

/// Multiply-adds of one learner step at batch `b`: forward passes of the target actor and critic,
/// the actor, and the critic twice (on replayed and on policy actions); the critic-loss backward
/// (weight and input gradients), the actor-loss backward through the critic (input gradients) and
/// through the actor (weight and input gradients).
pub fn step_macs(net: &NetworkConfig, b: usize) -> f64 {
    let dense = |input: usize, out: usize| {
        (input * net.hidden + (net.layers - 1) * (net.hidden + input) * net.hidden + net.hidden * out) as f64
    };
    let a = dense(net.observation_dim, net.action_dim);
    let c = dense(net.observation_dim + net.action_dim, net.atoms);
    b as f64 * (4.0 * a + 6.0 * c)
}

/// Median steps/s of `repeats × steps` learner steps at batch `b` on a pool of `threads` threads.
pub fn learner_rate(fused: bool, threads: usize, b: usize, repeats: usize, steps: usize) -> Result<f64> {
    let batch = random_batch(b, 1);
    let cfg = LearnerConfig { fused, threads: Some(threads), batch_size: b, ..LearnerConfig::default() };
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    let mut rates = Vec::new();
    pool.install(|| -> Result<()> {
        let mut l = Learner::new(cfg, NetworkConfig::default(), Sharing::Shared, 10, 1)?;
        for _ in 0..50 {
            l.step(0, &batch, None)?;
        }
        for _ in 0..repeats {
            let t = Instant::now();
            for _ in 0..steps {
                l.step(0, &batch, None)?;
            }
            rates.push(steps as f64 / t.elapsed().as_secs_f64());
        }
        Ok(())
    })?;
    Ok(median(&mut rates))
}

/// FLOP/s of repeated `m×k · k×n` candle matmuls (median of 5).
pub fn matmul_rate(m: usize, k: usize, n: usize, reps: usize) -> Result<f64> {
    use candle_core::{Device, Tensor};
    let a = Tensor::rand(-1f32, 1.0, (m, k), &Device::Cpu)?;
    let b = Tensor::rand(-1f32, 1.0, (k, n), &Device::Cpu)?;
    let mut rates = Vec::new();
    for _ in 0..5 {
        let t = Instant::now();
        for _ in 0..reps {
            std::hint::black_box(a.matmul(&b)?);
        }
        rates.push(2.0 * (m * k * n * reps) as f64 / t.elapsed().as_secs_f64());
    }
    Ok(median(&mut rates))
}

/// The machine's single-thread matmul peak, as candle reaches it on a large square product.
pub fn matmul_peak() -> Result<f64> {
    matmul_rate(1024, 1024, 1024, 8)
}

/// One actor's measured rate.
#[derive(Debug, Clone, Copy)]
pub struct ActorRate {
    /// Road segments its agents spread over.
    pub segments: usize,
    /// Agent decisions per second.
    pub decisions_per_s: f64,
    /// Microseconds per decision step (every agent once).
    pub us_per_step: f64,
}

/// Decisions per second of one actor of `agents` agents with the real (untrained) policy, measured
/// for `seconds` after 200 warm-up steps on a one-thread pool.
pub fn actor_rate(agents: usize, seconds: f64) -> Result<ActorRate> {
    let cfg = Config::default();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let mut set = PolicySet::init(&cfg.network, Sharing::Shared, agents, 1, &candle_core::Device::Cpu)?;
    set.training = Some(cfg.training_info());
    let mut a = Actor::new(cfg.actor.clone(), &cfg.segment(), 0, agents, set, 1)?;
    let (decisions, steps, dt) = pool.install(|| -> Result<(u64, u64, f64)> {
        for _ in 0..200 {
            a.step()?;
        }
        let (d0, start) = (a.decisions(), Instant::now());
        let mut steps = 0;
        while start.elapsed() < Duration::from_secs_f64(seconds) {
            a.step()?;
            for k in 0..a.policy().len() {
                a.take_pending(k);
            }
            a.take_episodes();
            steps += 1;
        }
        Ok((a.decisions() - d0, steps, start.elapsed().as_secs_f64()))
    })?;
    Ok(ActorRate {
        segments: a.segments().len(),
        decisions_per_s: decisions as f64 / dt,
        us_per_step: 1e6 * dt / steps.max(1) as f64,
    })
}

/// Which milestones a `shared` benchmark run goes on to after convergence.
#[derive(Debug, Clone, Copy)]
pub struct Milestones {
    /// Until it discriminates.
    pub discrimination: bool,
    /// Until it qualifies.
    pub qualification: bool,
}

/// The config of one convergence-benchmark run: `base` with `agents`, `sharing`, `seed`, a cap of
/// `cap_minutes`, stopping at convergence (`individual`) or at the milestones `stop` names (`shared`).
pub fn convergence_config(
    base: &Config,
    agents: usize,
    sharing: Sharing,
    seed: u64,
    cap_minutes: f64,
    stop: Milestones,
) -> Config {
    let mut cfg = base.clone();
    let r = &mut cfg.run;
    (r.agents, r.sharing, r.seed, r.max_minutes) = (agents, sharing, seed, cap_minutes);
    r.stop_on_convergence = true;
    r.stop_on_discrimination = stop.discrimination && sharing == Sharing::Shared;
    r.stop_on_qualification = stop.qualification && sharing == Sharing::Shared;
    cfg
}

/// One row of the convergence benchmark: the runs of one agent count and sharing.
#[derive(Debug, Clone)]
pub struct ConvergenceRow {
    /// Agents of every run.
    pub agents: usize,
    /// Their sharing.
    pub sharing: Sharing,
    /// Their summaries, one per seed.
    pub runs: Vec<Summary>,
}

/// The rows of a convergence benchmark: `shared` runs of `seeds` seeds for each of `shared`'s agent
/// counts, then `individual` runs of `individual_seeds` seeds for each of `individual`'s.
pub fn convergence_plan(
    shared: &[usize],
    seeds: u64,
    individual: &[usize],
    individual_seeds: u64,
) -> Vec<(usize, Sharing, u64)> {
    let shared = shared.iter().map(|&n| (n, Sharing::Shared, seeds));
    let individual =
        individual.iter().filter(|_| individual_seeds > 0).map(|&n| (n, Sharing::Individual, individual_seeds));
    shared.chain(individual).collect()
}

/// Where a convergence benchmark goes without `--out`: `runs/bench-convergence-<UTC time>`.
pub fn default_convergence_folder() -> std::path::PathBuf {
    let secs = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    Path::new("runs").join(format!("bench-convergence-{}", genepi_learner::folder::utc_stamp(secs)))
}

/// The convergence benchmark: for each `(agents, sharing, seeds)` of `plan`, runs of seeds 1..=seeds
/// from `base` ([`convergence_config`]: capped at `cap_minutes`, stopped as `stop` says), each in
/// `out/<sharing>-<agents>a-s<seed>`; `each_row` gets the rows so far after every row (to write the
/// tables as they grow), and its error type is the caller's.
pub fn convergence<E: From<Error>>(
    base: &Config,
    plan: &[(usize, Sharing, u64)],
    cap_minutes: f64,
    stop: Milestones,
    out: &std::path::Path,
    mut each_row: impl FnMut(&[ConvergenceRow]) -> std::result::Result<(), E>,
) -> std::result::Result<Vec<ConvergenceRow>, E> {
    let mut rows = Vec::new();
    for &(agents, sharing, seeds) in plan {
        let mut row = ConvergenceRow { agents, sharing, runs: Vec::new() };
        for seed in 1..=seeds {
            let cfg = convergence_config(base, agents, sharing, seed, cap_minutes, stop);
            let dir = out.join(format!("{sharing}-{agents}a-s{seed}"));
            tracing::info!(agents, %sharing, seed, dir = %dir.display(), "benchmark run");
            let s = crate::train(&cfg, &dir, |_| {})?;
            tracing::info!(
                converged = s.converged,
                time_to_convergence_s = ?s.time_to_convergence_s,
                time_to_discrimination_s = ?s.time_to_discrimination_s,
                "benchmark run done"
            );
            row.runs.push(s);
        }
        rows.push(row);
        each_row(&rows)?;
    }
    Ok(rows)
}

/// One run of a bench folder: its summary and its evaluation curve.
#[derive(Debug, Clone)]
pub struct BenchRun {
    /// The run's summary.json.
    pub summary: Summary,
    /// `(wall_time_s, eval/worst_score)` of its metrics.csv, rows with both.
    pub worst: Vec<(f32, f32)>,
}

/// A bench folder's runs by `(sharing, agents)`.
pub type BenchRuns = BTreeMap<(String, usize), Vec<BenchRun>>;

/// The runs of a `genepi bench convergence` folder (`--bench DIR`): its sub-folders that hold a
/// summary.json and a metrics.csv; refused when there is none.
pub fn bench_runs(dir: &Path) -> Result<BenchRuns> {
    let refuse = |path: &Path, problem: String| Error::Folder { flag: "--bench", path: path.to_path_buf(), problem };
    if !dir.is_dir() {
        return Err(refuse(dir, "no such folder (a `genepi bench convergence --out DIR` folder)".into()));
    }
    let mut runs = BenchRuns::new();
    for entry in std::fs::read_dir(dir).map_err(Error::io("reading", dir))? {
        let run = entry.map_err(Error::io("reading", dir))?.path();
        let (summary, metrics) = (run.join("summary.json"), run.join("metrics.csv"));
        if !summary.exists() || !metrics.exists() {
            continue;
        }
        let s = Summary::read(&summary).map_err(Error::io("reading", &summary))?;
        let table = MetricsTable::read(&metrics).map_err(Error::io("reading", &metrics))?;
        let col = |name: &str| table.column::<f32>(name).ok_or_else(|| refuse(&metrics, format!("no column {name}")));
        let (t, w) = (col("wall_time_s")?, col("eval/worst_score")?);
        let worst = t.into_iter().zip(w).filter_map(|(t, w)| Some((t?, w?))).collect();
        runs.entry((s.sharing.to_string(), s.agents)).or_default().push(BenchRun { summary: s, worst });
    }
    if runs.is_empty() {
        return Err(refuse(dir, "holds no benchmark runs (folders with summary.json and metrics.csv)".into()));
    }
    Ok(runs)
}

/// The per-run CSV of the convergence benchmark (`table.csv`).
pub fn summaries_csv(runs: &[&Summary]) -> String {
    let mut csv = String::from(
        "agents,sharing,seed,converged,time_to_convergence_s,steps_to_convergence,time_to_discrimination_s,steps_to_discrimination,time_to_qualification_s,steps_to_qualification,last_probe_braked_share,last_probe_violation_share,last_drive_collisions,wall_time_s,learner_steps\n",
    );
    let o = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v:.3}"));
    let u = |x: Option<u64>| x.map_or(String::new(), |v| v.to_string());
    let f = |x: Option<f32>| x.map_or(String::new(), |v| format!("{v:.4}"));
    for s in runs {
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{}\n",
            s.agents,
            s.sharing,
            s.seed,
            s.converged,
            o(s.time_to_convergence_s),
            u(s.steps_to_convergence),
            o(s.time_to_discrimination_s),
            u(s.steps_to_discrimination),
            o(s.time_to_qualification_s),
            u(s.steps_to_qualification),
            f(s.last_probe_braked_share),
            f(s.last_probe_violation_share),
            s.last_drive_collisions.map_or(String::new(), |c| c.to_string()),
            s.wall_time_s,
            s.learner_steps
        ));
    }
    csv
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bench_folder_gives_its_runs_by_sharing_and_agents_and_is_refused_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let e = bench_runs(&dir.path().join("none")).unwrap_err().to_string();
        assert!(e.starts_with("--bench ") && e.contains("no such folder"), "{e}");
        let e = bench_runs(dir.path()).unwrap_err().to_string();
        assert!(e.contains("holds no benchmark runs"), "{e}");
        for (name, sharing, curve) in
            [("a", Sharing::Shared, "1.5,0.2\n3.0,\n4.5,0.9"), ("b", Sharing::Individual, "2.0,0.1")]
        {
            let run = dir.path().join(name);
            std::fs::create_dir_all(&run).unwrap();
            Summary::new(3, sharing, 1).write(&run.join("summary.json")).unwrap();
            std::fs::write(run.join("metrics.csv"), format!("wall_time_s,eval/worst_score\n{curve}\n")).unwrap();
        }
        // A folder without both files is not a run.
        std::fs::create_dir_all(dir.path().join("notes")).unwrap();
        let runs = bench_runs(dir.path()).unwrap();
        assert_eq!(runs.keys().cloned().collect::<Vec<_>>(), [("individual".into(), 3), ("shared".to_string(), 3)]);
        assert_eq!(runs[&("shared".into(), 3)][0].worst, [(1.5, 0.2), (4.5, 0.9)], "rows with both cells");
        std::fs::write(dir.path().join("b/metrics.csv"), "wall_time_s\n2.0\n").unwrap();
        let e = bench_runs(dir.path()).unwrap_err().to_string();
        assert!(e.contains("b/metrics.csv") && e.contains("no column eval/worst_score"), "{e}");
    }

    #[test]
    fn medians_and_flops() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(median(&mut []).is_nan());
        // The work of a step is linear in the batch.
        let net = NetworkConfig::default();
        assert_eq!(step_macs(&net, 128), 2.0 * step_macs(&net, 64));
    }

    #[test]
    fn benchmark_runs_stop_where_their_sharing_says() {
        let stop = Milestones { discrimination: true, qualification: false };
        let c = convergence_config(&Config::default(), 6, Sharing::Individual, 3, 2.0, stop);
        assert!(c.run.stop_on_convergence && !c.run.stop_on_discrimination && !c.run.stop_on_qualification);
        let c = convergence_config(&Config::default(), 6, Sharing::Shared, 3, 2.0, stop);
        assert!(c.run.stop_on_discrimination && !c.run.stop_on_qualification);
        assert_eq!((c.run.agents, c.run.seed, c.run.max_minutes), (6, 3, 2.0));
    }
}
