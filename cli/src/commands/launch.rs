//! `genepi launch`: the run's plan as supervised local processes ([`genepi_run::launch`]).

use crate::run_flags::{TrainArgs, config_and_folder};
use anyhow::{Result, bail};
use genepi_run::launch::{self, LaunchOptions};
use std::path::PathBuf;

/// Flags of `genepi launch`.
#[derive(clap::Args, Debug, Clone)]
pub struct LaunchArgs {
    /// Actor processes (agents split evenly).
    #[arg(long, default_value_t = 1)]
    pub actors: usize,
    /// Replay shard processes.
    #[arg(long, default_value_t = 1)]
    pub shards: usize,
    /// Restarts of one child (shard, learner, evaluator or actor) before it is given up.
    #[arg(long, default_value_t = 5)]
    pub max_restarts: u32,
    /// Seconds between the learner's and the shards' checkpoints (what a restarted one resumes from).
    #[arg(long, default_value_t = 30.0)]
    pub checkpoint_every_s: f64,
    /// Seconds the processes get to stop cleanly before they are killed.
    #[arg(long, default_value_t = 15.0)]
    pub grace_s: f64,
    /// Prometheus metrics for every child on 127.0.0.1 from this port up: the learner on it, the
    /// evaluator on the next, then the shards, then the actors.
    #[arg(long)]
    pub metrics_base_port: Option<u16>,
    /// Replace the run that `--out` already holds (without it, such a folder is refused).
    #[arg(long)]
    pub overwrite: bool,
    /// Continue the run in this folder where its checkpoints left it (as `train --resume`); its
    /// config.toml is the config (flags still override it).
    #[arg(long, value_name = "RUN", conflicts_with_all = ["out", "config", "overwrite"])]
    pub resume: Option<PathBuf>,
    /// The training flags (as for `genepi train`).
    #[command(flatten)]
    pub train: TrainArgs,
}

/// Runs `genepi launch`.
pub fn run(args: &LaunchArgs) -> Result<()> {
    let (mut cfg, out) = config_and_folder(&args.train, args.resume.as_deref(), args.overwrite)?;
    if args.actors == 0 || args.actors > cfg.run.agents {
        bail!("--actors must be between 1 and the {} agents", cfg.run.agents);
    }
    if args.shards == 0 {
        bail!("--shards must be at least 1");
    }
    (cfg.run.actors, cfg.run.shards) = (args.actors, args.shards);
    let opts = options(args, out, std::env::current_exe()?);
    match launch::run(&genepi_run::plan(&cfg)?, &opts) {
        Ok(s) => {
            print!("{}", genepi_report::summary::text(&opts.out, &s));
            Ok(())
        }
        Err(e) => {
            eprintln!("launch: {e}");
            Err(e.into())
        }
    }
}

/// The launch options of `args`, writing to `out` and starting `exe`.
pub fn options(args: &LaunchArgs, out: PathBuf, exe: PathBuf) -> LaunchOptions {
    LaunchOptions {
        exe,
        out,
        max_restarts: args.max_restarts,
        checkpoint_every_s: args.checkpoint_every_s,
        grace_s: args.grace_s,
        metrics_base_port: args.metrics_base_port,
        resume: args.resume.is_some(),
    }
}

#[cfg(test)]
mod tests {
    use crate::cli::{Cli, Command};
    use crate::commands::roles::actor_config;
    use clap::Parser;
    use genepi_run::launch::{LaunchOptions, prepare};

    fn parse(args: &[String]) -> Command {
        Cli::try_parse_from(std::iter::once("genepi".to_owned()).chain(args.iter().cloned())).unwrap().command
    }

    /// `genepi train` runs the plan's actors; `genepi launch` starts processes whose command lines must
    /// resolve to exactly those actors (seeds included), with or without the explicit `--seed`.
    #[test]
    fn train_and_launch_start_the_same_actors_with_the_same_seeds() {
        let dir = tempfile::tempdir().unwrap();
        let mut cfg = genepi_run::Config::default();
        (cfg.run.agents, cfg.run.actors, cfg.run.shards, cfg.run.seed, cfg.run.insert_batch) = (7, 3, 2, 5, 12);
        cfg.actor.max_vehicles_per_segment = 4;
        let plan = genepi_run::plan(&cfg).unwrap();
        let opts = LaunchOptions {
            exe: "genepi".into(),
            out: dir.path().to_path_buf(),
            max_restarts: 0,
            checkpoint_every_s: 30.0,
            grace_s: 1.0,
            metrics_base_port: None,
            resume: false,
        };
        let mut port = 40_000;
        let prepared = prepare(&plan, &opts, || {
            port += 1;
            Ok(port)
        })
        .unwrap();
        let roles: Vec<&str> = prepared.children.iter().map(|c| c.role.as_str()).collect();
        assert_eq!(roles, ["replay-0", "replay-1", "learner", "evaluator", "actor-0", "actor-1", "actor-2"]);
        for (child, want) in prepared.children[4..].iter().zip(&plan.actors) {
            let without_seed: Vec<String> = {
                let i = child.args.iter().position(|a| a == "--seed").unwrap();
                [&child.args[..i], &child.args[i + 2..]].concat()
            };
            for args in [&child.args, &without_seed] {
                let Command::Actor(a) = parse(args) else { panic!("{args:?} is not an actor") };
                let got = actor_config(&a).unwrap();
                assert_eq!(
                    (&got.id, got.seed, got.first_agent, got.agents, got.insert_batch),
                    (&want.id, want.seed, want.first_agent, want.agents, want.insert_batch),
                    "{args:?}"
                );
                assert_eq!((&got.actor, &got.segment), (&want.actor, &want.segment));
            }
        }
        // The learner's command line resolves to the plan's learner.
        let Command::Learner(l) = parse(&prepared.children[2].args) else { panic!("not the learner") };
        let resolved = l.train.resolve().unwrap();
        assert_eq!(resolved, plan.config);
        assert_eq!(l.checkpoint_every_s, 30.0);
    }
}
