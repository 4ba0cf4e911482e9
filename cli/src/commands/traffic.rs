//! `genepi traffic`: the traffic-flow measurements of `genepi-traffic` (string stability, the
//! fundamental diagram, ring waves, headway/acceleration/jerk distributions) for a saved policy and for
//! IDM, for each population asked for; tables on stdout, CSV, JSON, markdown and figures in `--out`.

use anyhow::{Context, Result, bail};
use genepi_actor::{Driver, IdmDriver, PolicyDriver};
use genepi_learner::checkpoint::load_policy;
use genepi_qualify::readings::policy_road;
use genepi_report::out::OutDir;
use genepi_report::traffic::{figures, summary};
use genepi_run::config::Config;
use genepi_traffic::files::{self, Compared};
use genepi_traffic::{Population, TrafficPlan, TrafficReport, measure_all};
use std::path::PathBuf;

/// Flags of `genepi traffic`.
#[derive(clap::Args, Debug, Clone)]
pub struct TrafficArgs {
    /// A saved policy (`policy*.safetensors` of a run, or a learner checkpoint); without it only IDM is
    /// measured.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Leave IDM out (it is measured beside the policy by default, with the config's `[idm]`, for the first
    /// population only: IDM reads v* but not δ, and every population draws the same v*).
    #[arg(long)]
    pub no_idm: bool,
    /// Populations, comma-separated: `mixed` (δ and v* drawn as in training) and `delta=X` (every driver
    /// δ = X, v* drawn as in training).
    #[arg(long, value_delimiter = ',', default_value = "mixed,delta=1,delta=2")]
    pub populations: Vec<Population>,
    /// A smaller plan (fewer densities and disturbances, shorter runs): a first look in seconds.
    #[arg(long, conflicts_with = "plan")]
    pub quick: bool,
    /// The plan as TOML (`[string]`, `[diagram]`, `[[waves]]`, `[human]`; docs/TRAFFIC.md); default: the
    /// full plan.
    #[arg(long)]
    pub plan: Option<PathBuf>,
    /// TOML config (the road, `[motivation]`, `[idm]`; default: the training defaults; the road's speed
    /// limit, acceleration and decision interval follow the policy).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of every lane's draws (the same for every driver and population).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Draw the figures.
    #[arg(long)]
    pub plot: bool,
    /// The safety envelope of the policy.
    #[command(flatten)]
    pub envelope: crate::flags::EnvelopeArg,
    /// A folder of other models' `diagram.csv`, `waves.csv` and (optionally) `string.csv` in these columns
    /// (SUMO's Krauss and IDM: `python -m genepi.sumo.traffic --out DIR`), shown beside them in the tables
    /// and figures.
    #[arg(long)]
    pub compare: Option<PathBuf>,
}

fn load_plan(args: &TrafficArgs) -> Result<TrafficPlan> {
    if args.quick {
        return Ok(TrafficPlan::quick());
    }
    let Some(path) = &args.plan else { return Ok(TrafficPlan::default()) };
    let text = std::fs::read_to_string(path).with_context(|| format!("reading --plan {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("--plan {}", path.display()))
}

/// Runs `genepi traffic`.
pub fn run(args: &TrafficArgs) -> Result<()> {
    if args.checkpoint.is_none() && args.no_idm {
        bail!("nothing to measure: give --checkpoint, or leave out --no-idm");
    }
    if args.populations.is_empty() {
        bail!("--populations: give at least one");
    }
    let plan = load_plan(args)?;
    let base = Config::load_or_default(args.config.as_deref(), None)?;
    let set = match &args.checkpoint {
        Some(path) => {
            let mut set = load_policy(path, None)?;
            args.envelope.apply(&mut set);
            Some(set)
        }
        None => None,
    };
    let road = match &set {
        Some(set) => policy_road(base.segment(), set),
        None => base.segment(),
    };
    let out = OutDir::create(&args.out, "--out")?;
    let mut drivers: Vec<Box<dyn Driver + '_>> = Vec::new();
    if let Some(set) = &set {
        drivers.push(Box::new(PolicyDriver::new(set)));
    }
    if !args.no_idm {
        drivers.push(Box::new(IdmDriver { idm: base.idm.clone(), max_acceleration: road.road.max_acceleration }));
    }
    let reports = measure_all(&mut drivers, &road, &args.populations, &plan, args.seed, |r| {
        eprintln!(
            "{} / {}: string {:.1} s, diagram {:.1} s, waves {:.1} s, distributions {:.1} s",
            r.driver, r.population, r.seconds[0], r.seconds[1], r.seconds[2], r.seconds[3]
        )
    })?;
    let compared = match &args.compare {
        Some(dir) => Compared::load(dir).context("--compare")?,
        None => Compared::default(),
    };
    let summary = summary(&reports, &compared, &plan, &road, &base.idm);
    print!("{summary}");
    write_files(&out, &reports, &plan, &summary)?;
    if args.plot {
        figures(out.path(), &reports, &compared, &road, &base.idm)?;
    }
    println!("\nwritten to {}", args.out.display());
    Ok(())
}

fn write_files(out: &OutDir, reports: &[TrafficReport], plan: &TrafficPlan, summary: &str) -> Result<()> {
    out.json("traffic.json", &serde_json::json!({"plan": plan, "reports": reports}))?;
    out.write("summary.md", summary)?;
    let csv = files::csv(reports);
    out.write("string.csv", csv.string)?;
    out.write("diagram.csv", csv.diagram)?;
    out.write("waves.csv", csv.waves)?;
    out.write("ring-samples.csv", csv.samples)?;
    Ok(())
}
