//! [`plan`]: the one place a run config becomes the configs of the running system's parts (replay
//! shards, learner, actors, evaluator), with their seeds and defaults. The in-process runner
//! ([`crate::embedded`]), `genepi launch` ([`crate::launch`], which turns the same plan into command
//! lines) and the single-role commands all build their roles from here, so they cannot drift.

use crate::config::Config;
use crate::error::Result;
use genepi_actor::role::ActorRoleConfig;
use genepi_learner::role::LearnerRoleConfig;
use genepi_policy::Sharing;
use genepi_qualify::Evaluator;
use genepi_qualify::role::EvaluatorRoleConfig;
use genepi_replay::{RateLimiterConfig, ReplayServerConfig, SamplerConfig, TableSpec};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// Seconds between the learner's checkpoints when nothing says otherwise.
pub const CHECKPOINT_EVERY_S: f64 = 300.0;

/// Sampled batches the learner keeps ready per table (decoded on the I/O threads).
pub const PREFETCH: usize = 4;

/// One replay shard of a run.
#[derive(Debug, Clone)]
pub struct ShardPlan {
    /// Its name in logs and metrics (`replay-0`).
    pub id: String,
    /// Its tables and server settings.
    pub server: ReplayServerConfig,
}

/// Every part of a run, configured: what [`plan`] makes of a [`Config`].
#[derive(Debug, Clone)]
pub struct RunPlan {
    /// The validated config it was made from.
    pub config: Config,
    /// The replay shards (capacity and minimum size split evenly).
    pub shards: Vec<ShardPlan>,
    /// The learner.
    pub learner: LearnerRoleConfig,
    /// The actors (agents split evenly; seeds from [`actor_seed`]).
    pub actors: Vec<ActorRoleConfig>,
    /// The evaluator.
    pub evaluator: EvaluatorRoleConfig,
}

/// Validates `cfg` and configures every part of the run it describes.
pub fn plan(cfg: &Config) -> Result<RunPlan> {
    cfg.validate_training()?;
    let n = cfg.run.shards;
    let shards =
        (0..n).map(|s| ShardPlan { id: format!("replay-{s}"), server: replay_server_config(cfg, n, None) }).collect();
    let actors = (0..cfg.run.actors)
        .map(|k| {
            let (first, agents) = actor_share(cfg.run.agents, cfg.run.actors, k);
            actor_role(cfg, &format!("actor-{k}"), first, agents)
        })
        .collect();
    Ok(RunPlan {
        config: cfg.clone(),
        shards,
        learner: learner_role_config(cfg),
        actors,
        evaluator: evaluator_role_config(cfg)?,
    })
}

impl RunPlan {
    /// The learner writes its run folder (config.toml, metrics.csv, policies, summary.json) to `dir`.
    pub fn with_run_dir(mut self, dir: &Path) -> Self {
        self.learner.run_dir = Some(dir.to_path_buf());
        self
    }

    /// Every stateful part checkpoints under `dir` every `every_s` seconds: the learner in
    /// `learner-checkpoint/`, shard `s` in `replay-<s>-checkpoint/`.
    pub fn with_checkpoints(mut self, dir: &Path, every_s: f64) -> Self {
        self.learner.checkpoint_dir = Some(learner_checkpoint_dir(dir));
        self.learner.checkpoint_every_s = every_s;
        for s in &mut self.shards {
            s.server.checkpoint_dir = Some(dir.join(format!("{}-checkpoint", s.id)));
            s.server.checkpoint_interval_s = every_s;
        }
        self
    }
}

/// Where a run folder's learner checkpoint lives.
pub fn learner_checkpoint_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("learner-checkpoint")
}

/// One replay shard of `shards`: the run's tables with capacity and minimum size split evenly.
pub fn replay_server_config(cfg: &Config, shards: usize, checkpoint_dir: Option<PathBuf>) -> ReplayServerConfig {
    let shards = shards.max(1);
    let r = &cfg.replay;
    let (name, count) = match cfg.run.sharing {
        Sharing::Shared => ("shared".to_owned(), None),
        Sharing::Individual => ("agent-*".to_owned(), Some(cfg.run.agents)),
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

/// The learner of the run: no run folder, no checkpoints, a fresh start (see [`RunPlan`]'s
/// `with_*` for the others).
fn learner_role_config(cfg: &Config) -> LearnerRoleConfig {
    LearnerRoleConfig {
        learner: cfg.learner.clone(),
        network: cfg.network.clone(),
        sharing: cfg.run.sharing,
        agents: cfg.run.agents,
        seed: cfg.run.seed,
        publish_every_steps: cfg.run.publish_every_steps,
        prefetch: PREFETCH,
        prioritized: matches!(cfg.replay.sampler, SamplerConfig::Prioritized { .. }),
        checkpoint_dir: None,
        checkpoint_every_s: CHECKPOINT_EVERY_S,
        resume: false,
        stop_on_convergence: cfg.run.stop_on_convergence,
        stop_on_discrimination: cfg.run.stop_on_discrimination,
        stop_on_qualification: cfg.run.stop_on_qualification,
        max_duration: Some(Duration::from_secs_f64(cfg.run.max_minutes * 60.0)),
        run_dir: None,
        // The build that wrote it, as a comment (the file stays a valid `--config`).
        config_toml: toml::to_string(cfg)
            .ok()
            .map(|t| format!("# written by genepi {}\n{t}", genepi_policy::build::description())),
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

/// A stable 64-bit FNV-1a hash (seeds from names).
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3))
}

/// The seed of the roads and noise of the actor named `id` in a run seeded `run_seed`: the one
/// formula for every way an actor starts (in process, `launch`, `genepi actor`, replicas whose ids
/// differ only by host name).
pub fn actor_seed(run_seed: u64, id: &str) -> u64 {
    genepi_policy::policy_seed(run_seed ^ fnv1a(id), 1000)
}

/// The actor `id` driving agents `[first, first + agents)` with the run's acting, road and insert
/// settings and its [`actor_seed`].
pub fn actor_role(cfg: &Config, id: &str, first: u32, agents: usize) -> ActorRoleConfig {
    let mut a = ActorRoleConfig::new(id, cfg.actor.clone(), cfg.segment(), first, agents, actor_seed(cfg.run.seed, id));
    a.insert_batch = cfg.run.insert_batch;
    a
}

/// The evaluator role.
pub fn evaluator_role_config(cfg: &Config) -> Result<EvaluatorRoleConfig> {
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
        ind.run.sharing = Sharing::Individual;
        ind.run.agents = 3;
        let names: Vec<String> =
            replay_server_config(&ind, 1, None).table_configs().unwrap().into_iter().map(|t| t.name).collect();
        assert_eq!(names, vec!["agent-0", "agent-1", "agent-2"]);
    }

    #[test]
    fn the_plan_has_every_part_with_distinct_actor_seeds() {
        let mut cfg = Config::default();
        (cfg.run.agents, cfg.run.actors, cfg.run.shards, cfg.run.insert_batch) = (10, 3, 2, 8);
        let p = plan(&cfg).unwrap();
        assert_eq!(p.shards.iter().map(|s| s.id.as_str()).collect::<Vec<_>>(), ["replay-0", "replay-1"]);
        let shares: Vec<_> = p.actors.iter().map(|a| (a.first_agent, a.agents, a.insert_batch)).collect();
        assert_eq!(shares, [(0, 4, 8), (4, 3, 8), (7, 3, 8)]);
        let seeds: Vec<u64> = p.actors.iter().map(|a| a.seed).collect();
        assert!(seeds[0] != seeds[1] && seeds[1] != seeds[2] && seeds[0] != seeds[2], "{seeds:?}");
        assert_eq!(seeds[1], actor_seed(cfg.run.seed, "actor-1"));
        cfg.run.seed = 2;
        assert_ne!(plan(&cfg).unwrap().actors[1].seed, seeds[1], "the run seed reaches the actors");
        let dir = Path::new("/tmp/run");
        let p = p.with_run_dir(dir).with_checkpoints(dir, 30.0);
        assert_eq!(p.learner.checkpoint_dir.as_deref(), Some(Path::new("/tmp/run/learner-checkpoint")));
        assert_eq!(p.shards[1].server.checkpoint_dir.as_deref(), Some(Path::new("/tmp/run/replay-1-checkpoint")));
        assert_eq!(p.shards[1].server.checkpoint_interval_s, 30.0);
        cfg.run.actors = 0;
        assert!(plan(&cfg).unwrap_err().to_string().contains("run.actors"));
    }
}
