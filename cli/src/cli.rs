//! Command-line definitions.

use crate::commands;
use clap::{Parser, Subcommand};

/// genepi: one shared driving policy for heterogeneous, intrinsically motivated driver agents.
#[derive(Parser, Debug)]
#[command(name = "genepi", version = genepi_policy::build::description(), about)]
pub struct Cli {
    /// Log filter (tracing's env-filter syntax).
    #[arg(long, global = true, env = "GENEPI_LOG", default_value = "info", help_heading = "Logging (every command)")]
    pub log: String,
    /// Log lines as `text` (for people) or `json` (one object per line, for machines).
    #[arg(long, global = true, env = "GENEPI_LOG_FORMAT", value_parser = clap::builder::ValueParser::new(str::parse::<genepi_run::logging::LogFormat>), default_value = "text", help_heading = "Logging (every command)")]
    pub log_format: genepi_run::logging::LogFormat,
    /// What to run.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Train the shared policy (or the per-agent baseline) in one process and write a run folder.
    Train(commands::train::TrainCommand),
    /// Run the shards, the learner, the evaluator and N actors as local processes.
    Launch(commands::launch::LaunchArgs),
    /// Serve the learner (Learner and Policy services) over the replay shards.
    Learner(commands::roles::LearnerArgs),
    /// Drive road segments with the learner's latest parameters and feed the replay shards.
    Actor(commands::roles::ActorArgs),
    /// Evaluate the learner's latest parameters every few seconds and report to it.
    Evaluator(commands::roles::EvaluatorArgs),
    /// Evaluate a saved policy noise-free on a scenario: time series, metrics, figures.
    Eval(commands::eval::EvalArgs),
    /// The driving test of a saved policy (or of IDM): state probes and closed-loop cases, pass or fail.
    DriveTest(commands::drive_test::DriveTestArgs),
    /// Write a saved policy's actor as an ONNX model (`--checkpoint FILE --onnx OUT.onnx`).
    Export(commands::export::ExportArgs),
    /// Serve a saved policy over gRPC (`Policy.Act`, `Policy.Describe`).
    Serve(commands::serve::ServeArgs),
    /// Serve one replay shard over gRPC.
    Replay(commands::replay::ReplayArgs),
    /// Ask a server's gRPC health service whether it is serving (exit status 0 when it is).
    Health(commands::health::HealthArgs),
    /// Print what a learner (`Learner.Status`) or a replay shard (`Replay.Info`) reports, as JSON.
    Status(commands::status::StatusArgs),
    /// Drive one episode of a scenario with IDM drivers and print its metrics.
    Sim(commands::sim::SimArgs),
    /// Traffic-flow measurements of a saved policy beside IDM: string stability, the fundamental
    /// diagram, ring waves, headway/acceleration/jerk distributions (docs/TRAFFIC.md).
    Traffic(commands::traffic::TrafficArgs),
    /// The scalability report (Table 2, Figure 6) from a `bench convergence` folder.
    Report(commands::report::ReportArgs),
    /// Where every transition of a run went: its folder's accounting.json (exit 1 if any is unexplained).
    Audit(commands::audit::AuditArgs),
    /// Measure the figures of BENCHMARKS.md.
    Bench(commands::bench::BenchArgs),
    /// Print the shell completion script (bash, zsh, fish, elvish, powershell).
    Completions(commands::completions::CompletionsArgs),
}

impl Cli {
    /// The role and id every log line carries.
    pub fn identity(&self) -> anyhow::Result<genepi_run::logging::Identity> {
        let (role, id) = match &self.command {
            Command::Train(_) => ("train", "train".to_owned()),
            Command::Launch(_) => ("launch", "launch".to_owned()),
            Command::Learner(_) => ("learner", "learner".to_owned()),
            Command::Actor(a) => ("actor", a.resolved_id()?),
            Command::Evaluator(_) => ("evaluator", "evaluator".to_owned()),
            Command::Eval(_) => ("eval", "eval".to_owned()),
            Command::DriveTest(_) => ("drive-test", "drive-test".to_owned()),
            Command::Serve(_) => ("policy", "policy".to_owned()),
            Command::Export(_) => ("export", "export".to_owned()),
            Command::Replay(a) => {
                ("replay", genepi_run::logging::expand_id(&a.id).map_err(|e| anyhow::anyhow!("--id: {e}"))?)
            }
            Command::Sim(_) => ("sim", "sim".to_owned()),
            Command::Traffic(_) => ("traffic", "traffic".to_owned()),
            Command::Health(_) => ("health", "health".to_owned()),
            Command::Status(_) => ("status", "status".to_owned()),
            Command::Report(_) => ("report", "report".to_owned()),
            Command::Audit(_) => ("audit", "audit".to_owned()),
            Command::Bench(_) => ("bench", "bench".to_owned()),
            Command::Completions(_) => ("completions", "completions".to_owned()),
        };
        Ok(genepi_run::logging::Identity { role: role.into(), id })
    }

    /// Runs the chosen subcommand.
    pub fn run(self) -> anyhow::Result<()> {
        match self.command {
            Command::Train(a) => commands::train::run(&a),
            Command::Replay(a) => commands::replay::run(&a),
            Command::Serve(a) => commands::serve::run(&a),
            Command::Export(a) => commands::export::run(&a),
            Command::Eval(a) => commands::eval::run(&a),
            Command::DriveTest(a) => commands::drive_test::run(&a),
            Command::Launch(a) => commands::launch::run(&a),
            Command::Learner(a) => commands::roles::learner(&a),
            Command::Actor(a) => commands::roles::actor(&a),
            Command::Evaluator(a) => commands::roles::evaluator(&a),
            Command::Sim(a) => commands::sim::run(&a),
            Command::Traffic(a) => commands::traffic::run(&a),
            Command::Health(a) => commands::health::run(&a),
            Command::Status(a) => commands::status::run(&a),
            Command::Bench(a) => commands::bench::run(&a),
            Command::Report(a) => commands::report::run(&a),
            Command::Audit(a) => commands::audit::run(&a),
            Command::Completions(a) => commands::completions::run(&a, &mut <Cli as clap::CommandFactory>::command()),
        }
    }
}
