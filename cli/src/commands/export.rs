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
    print!("{}", genepi_report::policy::exported(&args.onnx, bytes.len(), &set, args.agent, &training));
    Ok(())
}
