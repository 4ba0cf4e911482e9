//! The run configuration turned into each role's configuration, so that the embedded trainer,
//! `genepi launch` and the single-role commands build their roles the same way.

use crate::config::Config;
use genepi_actor::role::{ActorRoleConfig, EvaluatorRoleConfig};
use genepi_actor::{Evaluator, Result as ActorResult};
use genepi_learner::role::LearnerRoleConfig;
use genepi_replay::{RateLimiterConfig, ReplayServerConfig, SamplerConfig, TableSpec};
use std::path::PathBuf;
use std::time::Duration;

/// One replay shard of `shards`: the run's tables with capacity and minimum size split evenly.
pub fn replay_server_config(cfg: &Config, shards: usize, checkpoint_dir: Option<PathBuf>) -> ReplayServerConfig {
    let shards = shards.max(1);
    let r = &cfg.replay;
    let (name, count) = match cfg.run.sharing {
        genepi_policy::Sharing::Shared => ("shared".to_owned(), None),
        genepi_policy::Sharing::Individual => ("agent-*".to_owned(), Some(cfg.run.agents)),
    };
    let min_size = r.rate_limiter.min_size_to_sample.div_ceil(shards as u64).max(1);
    let rate_limiter = RateLimiterConfig {
        min_size_to_sample: min_size,
        samples_per_insert: r.rate_limiter.samples_per_insert,
        error_buffer: r.rate_limiter.error_buffer / shards as f64,
    }
    .with_band_at_least(cfg.learner.batch_size);
    ReplayServerConfig {
        tables: vec![TableSpec {
            name,
            count,
            capacity: r.capacity.div_ceil(shards),
            observation_dim: cfg.network.observation_dim,
            action_dim: cfg.network.action_dim,
            sampler: r.sampler.clone(),
            max_times_sampled: r.max_times_sampled,
            rate_limiter,
        }],
        checkpoint_dir,
        seed: cfg.run.seed,
        ..Default::default()
    }
}

/// The learner role of the run, writing its run folder to `run_dir`.
pub fn learner_role_config(
    cfg: &Config,
    run_dir: Option<PathBuf>,
    checkpoint_dir: Option<PathBuf>,
    resume: bool,
) -> LearnerRoleConfig {
    LearnerRoleConfig {
        learner: cfg.learner.clone(),
        network: cfg.network.clone(),
        sharing: cfg.run.sharing,
        agents: cfg.run.agents,
        seed: cfg.run.seed,
        publish_every_steps: cfg.run.publish_every_steps,
        prefetch: 4,
        prioritized: matches!(cfg.replay.sampler, SamplerConfig::Prioritized { .. }),
        checkpoint_dir,
        checkpoint_every_s: 300.0,
        resume,
        stop_on_convergence: cfg.run.stop_on_convergence,
        stop_on_discrimination: cfg.run.stop_on_discrimination,
        stop_on_qualification: cfg.run.stop_on_qualification,
        max_duration: Some(Duration::from_secs_f64(cfg.run.max_minutes * 60.0)),
        run_dir,
        config_toml: toml::to_string(cfg).ok(),
        training: cfg.training_info(),
        server: Default::default(),
        criteria: genepi_learner::reports::Criteria { pass_score: cfg.eval.pass_score, seeds: cfg.eval.seeds.len() },
    }
}

/// The agents `[first, first + n)` that actor `k` of `actors` drives.
pub fn actor_share(agents: usize, actors: usize, k: usize) -> (u32, usize) {
    let actors = actors.max(1);
    let base = agents / actors;
    let extra = agents % actors;
    let n = base + usize::from(k < extra);
    let first = k * base + k.min(extra);
    (first as u32, n)
}

/// Actor `k` of `actors`.
pub fn actor_role_config(cfg: &Config, k: usize, actors: usize) -> ActorRoleConfig {
    let (first, n) = actor_share(cfg.run.agents, actors, k);
    let mut a = ActorRoleConfig::new(
        &format!("actor-{k}"),
        cfg.actor.clone(),
        cfg.segment(),
        first,
        n,
        genepi_policy::policy_seed(cfg.run.seed, 1000 + k),
    );
    a.insert_batch = cfg.run.insert_batch;
    a
}

/// The evaluator role.
pub fn evaluator_role_config(cfg: &Config) -> ActorResult<EvaluatorRoleConfig> {
    let evaluator =
        Evaluator::new(cfg.eval.clone(), cfg.segment(), cfg.run.agents, cfg.actor.max_vehicles_per_segment)?
            .with_drive_test(cfg.drive_test.clone())?;
    Ok(EvaluatorRoleConfig { id: "evaluator".into(), evaluator, stats: Default::default() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn agents_split_over_actors() {
        assert_eq!(actor_share(10, 1, 0), (0, 10));
        assert_eq!((0..3).map(|k| actor_share(10, 3, k)).collect::<Vec<_>>(), vec![(0, 4), (4, 3), (7, 3)]);
        assert_eq!(actor_share(1000, 4, 3), (750, 250));
    }

    #[test]
    fn shards_split_capacity_and_minimum_size() {
        let cfg = Config::default();
        let r = replay_server_config(&cfg, 2, None);
        assert_eq!(r.tables[0].capacity, 25_000);
        assert_eq!(r.tables[0].rate_limiter.min_size_to_sample, 500);
        r.validate().unwrap();
        let mut ind = Config::default();
        ind.run.sharing = genepi_policy::Sharing::Individual;
        ind.run.agents = 3;
        let names: Vec<String> =
            replay_server_config(&ind, 1, None).table_configs().unwrap().into_iter().map(|t| t.name).collect();
        assert_eq!(names, vec!["agent-0", "agent-1", "agent-2"]);
    }
}
