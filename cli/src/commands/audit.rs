//! `genepi audit RUN`: the run folder's accounting of transitions (`accounting.json`, written by the
//! learner every second): where every transition each actor life generated went, and how many no rule
//! explains. Exit status 1 when that is not 0.

use anyhow::{Result, bail};
use genepi_learner::accounting::Ledger;
use std::path::PathBuf;

/// Flags of `genepi audit`.
#[derive(clap::Args, Debug, Clone)]
pub struct AuditArgs {
    /// A run folder (`genepi train --out`, a learner's `--out`).
    pub run: PathBuf,
    /// Print the whole ledger (every writer's account and every shard's holding) as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs `genepi audit`.
pub fn run(args: &AuditArgs) -> Result<()> {
    let path = args.run.join(genepi_learner::folder::ACCOUNTING);
    if !path.is_file() {
        bail!("{}: no accounting.json (a run folder written by this version's learner)", args.run.display());
    }
    let ledger = Ledger::read(&path).map_err(anyhow::Error::msg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&ledger)?);
    } else {
        println!(
            "{}: {} writers, {} shards, as of {:.1} s into the run\n",
            path.display(),
            ledger.writers.len(),
            ledger.shards.len(),
            ledger.wall_time_s
        );
        print!("{}", ledger.reconciliation);
    }
    let unexplained = ledger.reconciliation.unexplained;
    if unexplained > 0 {
        bail!("{unexplained} transitions are unexplained");
    }
    Ok(())
}
