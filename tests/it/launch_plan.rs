//! `genepi train` and `genepi launch` start the same roles: the command lines `launch` gives its
//! children parse, through the CLI's own parser, back into the plan's actors and learner.

use clap::Parser;
use genepi_cli::cli::{Cli, Command};
use genepi_cli::commands::roles::actor_config;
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
