//! `genepi report`: the scalability report from a `genepi bench convergence` folder: the paper's
//! Table 2 for this project (markdown and CSV) and its Figure 6 (worst agent's evaluation score
//! against wall-clock time, `shared` against `individual`).

use anyhow::Result;
use genepi_report::out::OutDir;
use genepi_report::scalability::{figure6, table2};
use std::path::PathBuf;

/// Flags of `genepi report`.
#[derive(clap::Args, Debug, Clone)]
pub struct ReportArgs {
    /// A folder written by `genepi bench convergence`.
    #[arg(long)]
    pub bench: PathBuf,
    /// Where the report goes (default: the bench folder).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `genepi report`.
pub fn run(args: &ReportArgs) -> Result<()> {
    let runs = genepi_run::bench::bench_runs(&args.bench)?;
    let out = OutDir::create(args.out.as_ref().unwrap_or(&args.bench), "--out")?;
    let (t, csv) = table2(&runs);
    out.write("table2.md", t.markdown())?;
    out.write("table2.csv", csv)?;
    print!("{}", t.render());
    for path in figure6(out.path(), &runs)? {
        println!("{}", path.display());
    }
    println!("table2.md, table2.csv and figures in {}", out.path().display());
    Ok(())
}
