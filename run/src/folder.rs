//! What a run folder must hold before a run writes into it or continues from it: a fresh run never
//! replaces another silently, and a resume needs the run's config and a learner checkpoint.

use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

fn folder(flag: &'static str, path: &Path, problem: String) -> Error {
    Error::Folder { flag, path: path.to_path_buf(), problem }
}

/// Files that say a folder holds a run.
const RUN_FILES: [&str; 3] = ["summary.json", "metrics.csv", "config.toml"];

/// Refuses an `--out` folder that already holds a run unless `overwrite` (a run is never replaced
/// silently), and one that is a file.
pub fn check_out_dir(out: &Path, overwrite: bool) -> Result<()> {
    if out.exists() && !out.is_dir() {
        return Err(folder("--out", out, "is a file, not a folder".into()));
    }
    if let Some(f) = RUN_FILES.iter().find(|f| out.join(f).exists())
        && !overwrite
    {
        return Err(folder(
            "--out",
            out,
            format!("holds a run already ({f}); choose another folder, or pass --overwrite to replace it"),
        ));
    }
    Ok(())
}

/// The folder a fresh run writes to: `out`, or a new folder under `runs/` named after its time, agents,
/// sharing and seed; refused ([`check_out_dir`]) when it holds a run already, unless `overwrite`.
pub fn fresh_run_folder(out: Option<&Path>, cfg: &crate::Config, overwrite: bool) -> Result<PathBuf> {
    let out = out.map(Path::to_owned).unwrap_or_else(|| {
        genepi_learner::folder::fresh_run_dir(Path::new("runs"), cfg.run.agents, cfg.run.sharing, cfg.run.seed)
    });
    check_out_dir(&out, overwrite)?;
    Ok(out)
}

/// The `config.toml` of the run in `run`, to resume it: refused when `run` holds no run or no learner
/// checkpoint to continue from.
pub fn resumable(run: &Path) -> Result<PathBuf> {
    let config = run.join("config.toml");
    if !config.is_file() {
        return Err(folder("--resume", run, "holds no run (no config.toml)".into()));
    }
    let ckpt = genepi_learner::checkpoint::path_in(&crate::plan::learner_checkpoint_dir(run));
    if !ckpt.is_file() {
        return Err(folder(
            "--resume",
            run,
            format!(
                "holds no learner checkpoint ({}): the run stopped before its first checkpoint, or was made by a genepi that did not checkpoint `train` runs",
                ckpt.display()
            ),
        ));
    }
    Ok(config)
}

/// Where a learner role checkpoints, and whether it continues from a checkpoint there: `resume`
/// continues from that folder; `checkpoint_dir` with `auto_resume` continues when the folder holds a
/// learner checkpoint and starts afresh when it holds none (an orchestrator restarting a learner with
/// one fixed command line); `checkpoint_dir` alone starts afresh.
pub fn learner_checkpoints(
    resume: Option<&Path>,
    checkpoint_dir: Option<&Path>,
    auto_resume: bool,
) -> (Option<PathBuf>, bool) {
    match (resume, checkpoint_dir) {
        (Some(r), _) => (Some(r.to_owned()), true),
        (None, Some(c)) if auto_resume => {
            let found = genepi_learner::checkpoint::path_in(c).exists();
            if !found {
                tracing::info!(dir = %c.display(), "no learner checkpoint yet: starting afresh (--auto-resume)");
            }
            (Some(c.to_owned()), found)
        }
        (None, c) => (c.map(Path::to_owned), false),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_resume_continues_only_from_a_checkpoint_that_is_there() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        assert_eq!(learner_checkpoints(None, Some(d), true), (Some(d.to_owned()), false));
        std::fs::write(genepi_learner::checkpoint::path_in(d), b"x").unwrap();
        assert_eq!(learner_checkpoints(None, Some(d), true), (Some(d.to_owned()), true));
        assert_eq!(learner_checkpoints(None, Some(d), false), (Some(d.to_owned()), false));
        assert_eq!(learner_checkpoints(Some(d), None, false), (Some(d.to_owned()), true));
        assert_eq!(learner_checkpoints(None, None, false), (None, false));
    }

    #[test]
    fn a_folder_holding_a_run_is_not_replaced_silently() {
        let dir = tempfile::tempdir().unwrap();
        check_out_dir(&dir.path().join("new"), false).unwrap();
        check_out_dir(dir.path(), false).unwrap();
        std::fs::write(dir.path().join("metrics.csv"), "t\n").unwrap();
        let e = check_out_dir(dir.path(), false).unwrap_err().to_string();
        assert!(e.contains("holds a run already (metrics.csv)") && e.contains("--overwrite"), "{e}");
        check_out_dir(dir.path(), true).unwrap();
        let file = dir.path().join("metrics.csv");
        assert!(check_out_dir(&file, true).unwrap_err().to_string().contains("is a file"));
    }

    #[test]
    fn a_resume_needs_the_config_and_a_learner_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        assert!(resumable(dir.path()).unwrap_err().to_string().contains("no config.toml"));
        std::fs::write(dir.path().join("config.toml"), "").unwrap();
        assert!(resumable(dir.path()).unwrap_err().to_string().contains("holds no learner checkpoint"));
        let ckpt = genepi_learner::checkpoint::path_in(&crate::plan::learner_checkpoint_dir(dir.path()));
        std::fs::create_dir_all(ckpt.parent().unwrap()).unwrap();
        std::fs::write(&ckpt, b"x").unwrap();
        assert_eq!(resumable(dir.path()).unwrap(), dir.path().join("config.toml"));
    }
}
