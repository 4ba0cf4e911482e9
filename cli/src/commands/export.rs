//! `genepi export`: a saved policy's actor in another format (ONNX).

use anyhow::{Context, Result, anyhow, bail};
use genepi_policy::service::default_training;
use std::path::PathBuf;

/// Flags of `genepi export`.
#[derive(clap::Args, Debug, Clone)]
pub struct ExportArgs {
    /// A `policy*.safetensors` of a run, or a learner checkpoint (`learner.safetensors`).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Write the actor as an ONNX model here: input `observation` [batch, 11] (the features of the
    /// policy's observation layout, docs/ROAD.md, in order), output `acceleration` [batch, 1] in m/s²
    /// (without the safety envelope, which needs physical states).
    #[arg(long)]
    pub onnx: PathBuf,
    /// The agent whose policy to export (with `individual` sharing every agent has its own; with
    /// `shared` every agent's is the same one).
    #[arg(long, default_value_t = 0)]
    pub agent: usize,
    /// Replace an existing file at `--onnx`.
    #[arg(long)]
    pub overwrite: bool,
}

/// Runs `genepi export`.
pub fn run(args: &ExportArgs) -> Result<()> {
    let set = genepi_learner::checkpoint::load_policy(&args.checkpoint, None)?;
    if args.agent >= set.agents() {
        bail!("--agent {}: the policy drives agents 0..{} only", args.agent, set.agents());
    }
    if args.onnx.is_dir() {
        bail!("--onnx {}: is a folder; name the .onnx file to write", args.onnx.display());
    }
    if args.onnx.exists() && !args.overwrite {
        bail!("--onnx {}: exists already; pass --overwrite to replace it", args.onnx.display());
    }
    let training = set.training.clone().unwrap_or_else(default_training);
    let source = [("genepi.source", args.checkpoint.display().to_string())];
    let bytes = genepi_policy::onnx::export(&set, args.agent, &training, &source).map_err(|e| anyhow!("{e}"))?;
    std::fs::write(&args.onnx, &bytes).with_context(|| format!("--onnx {}: writing", args.onnx.display()))?;
    println!(
        "wrote {} ({} bytes): policy version {}, {} sharing, agent {}; input `{}` [batch, {}], output `{}` [batch, 1] in m/s² (max {} m/s²)",
        args.onnx.display(),
        bytes.len(),
        set.version,
        set.sharing(),
        args.agent,
        genepi_policy::onnx::INPUT,
        set.config().observation_dim,
        genepi_policy::onnx::OUTPUT,
        training.max_acceleration
    );
    println!(
        "observation layout {} ({})",
        set.layout(),
        if set.config().monotone() { "monotone actor" } else { "D2RL actor" }
    );
    if let Some(e) = set.envelope() {
        println!(
            "note: the policy drives with the safety envelope (leader braking {} m/s², standstill margin {} m), which needs \
             the physical gap and speeds: the ONNX graph leaves it out; apply acceleration = min(acceleration, a_safe) \
             as docs/DRIVING.md gives it (Policy.Act and genepi.load_policy(...).act_states apply it)",
            e.leader_deceleration, e.margin_m
        );
    }
    Ok(())
}
