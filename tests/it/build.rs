//! The build itself: `cargo test --workspace` must reuse what `cargo build` compiled for the binary, so
//! no test-only dependency (or workspace member) may change the features of a crate the binary uses
//! (cargo would then compile that crate, and everything above it, a second time).

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

/// `name version` → its feature sets (one per way it is built: for the target, for build scripts and
/// proc-macros), as `cargo tree` resolves them with these arguments.
fn features(args: &[&str]) -> BTreeMap<String, BTreeSet<String>> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["tree", "--locked", "--prefix", "none", "--no-dedupe", "-f", "{p}|{f}"])
        .args(args)
        .output()
        .expect("cargo runs");
    assert!(out.status.success(), "cargo tree {args:?}: {}", String::from_utf8_lossy(&out.stderr));
    let mut all: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
    for l in String::from_utf8(out.stdout).unwrap().lines() {
        if let Some((p, f)) = l.split_once('|') {
            // `name vX.Y.Z (path)` → `name vX.Y.Z`; proc-macro markers and the like dropped.
            let id: Vec<&str> = p.split_whitespace().take(2).collect();
            all.entry(id.join(" ")).or_default().insert(f.trim().to_owned());
        }
    }
    all
}

#[test]
fn the_test_command_compiles_no_dependency_of_the_binary_a_second_time() {
    let binary = features(&["-p", "genepi", "-e", "normal,build"]);
    let tests = features(&["--workspace", "-e", "normal,build,dev"]);
    assert!(binary.len() > 100 && binary.contains_key("genepi-sim v0.1.0"), "{binary:?}");
    let differ: Vec<String> = binary
        .iter()
        .filter_map(|(id, f)| {
            let t = tests.get(id).expect("the test build holds every crate of the binary");
            (t != f).then(|| format!("{id}: binary {f:?}, tests {t:?}"))
        })
        .collect();
    assert!(
        differ.is_empty(),
        "test-only dependencies change these crates' features (align them in the workspace Cargo.toml):\n{}",
        differ.join("\n")
    );
}
