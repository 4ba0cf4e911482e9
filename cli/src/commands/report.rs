//! `genepi report`: the scalability report from a `genepi bench convergence` folder: the paper's
//! Table 2 for this project (markdown and CSV) and its Figure 6 (worst agent's evaluation score
//! against wall-clock time, `shared` against `individual`).

use anyhow::{Context, Result, bail};
use genepi_learner::summary::Summary;
use genepi_report::scalability::{BenchRun, BenchRuns, figure6, table2};
use std::path::{Path, PathBuf};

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

fn read_curve(path: &Path) -> Result<Vec<(f32, f32)>> {
    let table =
        genepi_learner::metrics_csv::MetricsTable::read(path).with_context(|| format!("reading {}", path.display()))?;
    let col = |name: &str| table.column::<f32>(name).with_context(|| format!("{}: no column {name}", path.display()));
    let (t, w) = (col("wall_time_s")?, col("eval/worst_score")?);
    Ok(t.into_iter().zip(w).filter_map(|(t, w)| Some((t?, w?))).collect())
}

/// Runs `genepi report`.
pub fn run(args: &ReportArgs) -> Result<()> {
    if !args.bench.is_dir() {
        anyhow::bail!(
            "--bench {}: no such folder (a `genepi bench convergence --out DIR` folder)",
            args.bench.display()
        );
    }
    let out = args.out.clone().unwrap_or_else(|| args.bench.clone());
    std::fs::create_dir_all(&out).map_err(|e| anyhow::anyhow!("creating --out {}: {e}", out.display()))?;
    let mut runs = BenchRuns::new();
    for entry in std::fs::read_dir(&args.bench).with_context(|| format!("reading {}", args.bench.display()))? {
        let dir = entry?.path();
        let (summary, metrics) = (dir.join("summary.json"), dir.join("metrics.csv"));
        if !summary.exists() || !metrics.exists() {
            continue;
        }
        let s = Summary::read(&summary)?;
        let worst = read_curve(&metrics)?;
        runs.entry((s.sharing.clone(), s.agents)).or_default().push(BenchRun { summary: s, worst });
    }
    if runs.is_empty() {
        bail!("{} holds no benchmark runs (folders with summary.json and metrics.csv)", args.bench.display());
    }
    let (t, csv) = table2(&runs);
    std::fs::write(out.join("table2.md"), t.markdown())?;
    std::fs::write(out.join("table2.csv"), csv)?;
    print!("{}", t.render());
    for path in figure6(&out, &runs)? {
        println!("{}", path.display());
    }
    println!("table2.md, table2.csv and figures in {}", out.display());
    Ok(())
}
