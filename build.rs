//! Records the git commit the binary is built from as `GENEPI_GIT_COMMIT`, which `src/main.rs` hands to
//! `genepi_policy::build::set_commit` so that run folders and policy files say which code made them.
//! Only this package (the binary and the integration tests) is rebuilt when HEAD moves: the libraries
//! read the commit at run time. `GENEPI_GIT_COMMIT` in the environment wins (a build from a source
//! archive or in a container without `.git`); without either it is `unknown`.

use std::path::Path;
use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().ok()?;
    let s = String::from_utf8(out.stdout).ok()?.trim().to_owned();
    (out.status.success() && !s.is_empty()).then_some(s)
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=GENEPI_GIT_COMMIT");
    let commit = match std::env::var("GENEPI_GIT_COMMIT") {
        Ok(c) if !c.trim().is_empty() => c.trim().to_owned(),
        _ => git(&["rev-parse", "HEAD"]).unwrap_or_else(|| "unknown".to_owned()),
    };
    // Rebuild when HEAD moves (a checkout, or a commit on the current branch), not on every edit. Only
    // files that exist are named: a missing one would rerun this script on every build.
    let mut watched = vec![git(&["rev-parse", "--git-path", "HEAD"])];
    if let Some(branch) = git(&["symbolic-ref", "-q", "HEAD"]) {
        watched.push(git(&["rev-parse", "--git-path", &branch]));
        watched.push(git(&["rev-parse", "--git-path", "packed-refs"]));
    }
    for path in watched.into_iter().flatten() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join(&path);
        if p.exists() {
            println!("cargo:rerun-if-changed={}", p.display());
        }
    }
    println!("cargo:rustc-env=GENEPI_GIT_COMMIT={commit}");
}
