//! The deploy files cannot drift from the binary: every command line and environment variable in
//! `deploy/` (Dockerfile, docker-compose.yml, Kubernetes manifests) goes through the CLI's own parser.
//! Environment variables must be ones the subcommand reads (clap `env`), and their values must parse.

use clap::{CommandFactory, Parser};
use genepi::cli::Cli;
use serde::Deserialize as _;
use serde_yaml::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// One container's invocation: where it came from, its arguments after `genepi`, its environment.
#[derive(Debug, Clone)]
struct Invocation {
    origin: String,
    args: Vec<String>,
    env: BTreeMap<String, String>,
    /// Every variable must be one the command reads (false for health checks, which run inside a
    /// container whose environment is set for its main command).
    strict: bool,
}

fn deploy_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy")
}

/// Compose `${VAR...}` interpolations become a placeholder value.
fn interpolate(s: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find("${") {
        out.push_str(&rest[..i]);
        let end = rest[i..].find('}').map_or(rest.len(), |e| i + e + 1);
        out.push_str("placeholder");
        rest = &rest[end..];
    }
    out.push_str(rest);
    out
}

fn strings(v: &Value, what: &str) -> Vec<String> {
    v.as_sequence()
        .unwrap_or_else(|| panic!("{what}: expected a list (exec form), got {v:?}"))
        .iter()
        .map(|x| match x {
            Value::String(s) => interpolate(s),
            Value::Number(n) => n.to_string(),
            Value::Bool(b) => b.to_string(),
            other => panic!("{what}: {other:?} is not a string"),
        })
        .collect()
}

/// The Dockerfile's default command and environment.
fn dockerfile() -> (Vec<String>, BTreeMap<String, String>) {
    let text = std::fs::read_to_string(deploy_dir().join("Dockerfile")).unwrap();
    // Only the runtime stage (after the last FROM) describes the image.
    let runtime = text.rsplit("\nFROM ").next().unwrap();
    let mut cmd = None;
    let mut entrypoint = None;
    let mut env = BTreeMap::new();
    for line in runtime.lines() {
        if let Some(rest) = line.strip_prefix("CMD ") {
            cmd = Some(serde_json::from_str::<Vec<String>>(rest).expect("CMD in exec form"));
        } else if let Some(rest) = line.strip_prefix("ENTRYPOINT ") {
            entrypoint = Some(serde_json::from_str::<Vec<String>>(rest).expect("ENTRYPOINT in exec form"));
        } else if let Some(rest) = line.strip_prefix("ENV ") {
            let (k, v) = rest.split_once('=').expect("ENV KEY=value");
            env.insert(k.to_owned(), v.to_owned());
        }
    }
    assert_eq!(entrypoint.unwrap(), ["/usr/local/bin/genepi"]);
    assert!(runtime.contains("\nUSER 10001"), "the runtime image runs as a non-root user");
    (cmd.expect("a default CMD"), env)
}

fn compose(image_env: &BTreeMap<String, String>) -> Vec<Invocation> {
    let text = std::fs::read_to_string(deploy_dir().join("docker-compose.yml")).unwrap();
    let mut doc: Value = serde_yaml::from_str(&text).unwrap();
    doc.apply_merge().unwrap();
    let services = doc["services"].as_mapping().expect("services");
    let mut out = Vec::new();
    for (name, svc) in services {
        let mut svc = svc.clone();
        svc.apply_merge().unwrap();
        let name = name.as_str().unwrap();
        let mut env = image_env.clone();
        if let Some(m) = svc["environment"].as_mapping() {
            for (k, v) in m {
                let v = match v {
                    Value::String(s) => interpolate(s),
                    other => serde_yaml::to_string(other).unwrap().trim().to_owned(),
                };
                env.insert(k.as_str().unwrap().to_owned(), v);
            }
        }
        let args = strings(&svc["command"], &format!("compose {name}.command"));
        out.push(Invocation { origin: format!("docker-compose.yml {name}"), args, env: env.clone(), strict: true });
        if let Some(test) = svc.get("healthcheck").and_then(|h| h.get("test")) {
            let test = strings(test, &format!("compose {name}.healthcheck"));
            assert_eq!(test[..2], ["CMD", "/usr/local/bin/genepi"], "{name}: health checks run the binary");
            out.push(Invocation {
                origin: format!("docker-compose.yml {name} healthcheck"),
                args: test[2..].to_vec(),
                env,
                strict: false,
            });
        }
    }
    out
}

fn kubernetes(image_env: &BTreeMap<String, String>) -> Vec<Invocation> {
    let mut out = Vec::new();
    let dir = deploy_dir().join("k8s");
    let mut files: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    for path in files.iter().filter(|p| p.extension().is_some_and(|e| e == "yaml")) {
        let text = std::fs::read_to_string(path).unwrap();
        for doc in serde_yaml::Deserializer::from_str(&text) {
            let doc = Value::deserialize(doc).unwrap();
            let kind = doc["kind"].as_str().unwrap_or_default();
            if !["Deployment", "StatefulSet"].contains(&kind) {
                continue;
            }
            for c in doc["spec"]["template"]["spec"]["containers"].as_sequence().unwrap() {
                let origin = format!(
                    "{} {kind} {}",
                    path.file_name().unwrap().to_string_lossy(),
                    doc["metadata"]["name"].as_str().unwrap_or("?")
                );
                assert_eq!(c["image"].as_str(), Some("genepi"), "{origin}: the genepi image");
                assert!(c.get("command").is_none(), "{origin}: keep the image's entrypoint; pass args");
                let mut env = image_env.clone();
                for e in c["env"].as_sequence().map(Vec::as_slice).unwrap_or_default() {
                    let value = match (&e["value"], e.get("valueFrom")) {
                        (Value::String(v), None) => v.clone(),
                        (_, Some(_)) => "placeholder-from-secret".to_owned(),
                        (v, None) => panic!("{origin}: env {:?} has no string value: {v:?}", e["name"]),
                    };
                    env.insert(e["name"].as_str().unwrap().to_owned(), value);
                }
                out.push(Invocation { origin, args: strings(&c["args"], "args"), env, strict: true });
            }
        }
    }
    out
}

/// The command line clap would see: the arguments, then each environment variable turned into the
/// flag that reads it (unless the arguments already give that flag).
fn command_line(inv: &Invocation) -> Vec<String> {
    let mut root = Cli::command();
    root.build();
    let sub_name = inv.args.first().unwrap_or_else(|| panic!("{}: no subcommand", inv.origin));
    let sub = root
        .find_subcommand(sub_name)
        .unwrap_or_else(|| panic!("{}: `{sub_name}` is not a genepi subcommand", inv.origin))
        .clone();
    let mut argv = vec!["genepi".to_owned()];
    argv.extend(inv.args.iter().cloned());
    for (name, value) in &inv.env {
        let arg =
            sub.get_arguments().chain(root.get_arguments()).find(|a| a.get_env().is_some_and(|e| e == name.as_str()));
        let Some(arg) = arg else {
            assert!(!inv.strict, "{}: `genepi {sub_name}` reads no environment variable {name}", inv.origin);
            continue;
        };
        let long = arg.get_long().expect("env-backed flags have a long name");
        let given = inv.args.iter().any(|a| a == &format!("--{long}") || a.starts_with(&format!("--{long}=")));
        if given {
            continue;
        }
        if arg.get_action().takes_values() {
            argv.push(format!("--{long}={value}"));
        } else {
            assert!(["true", "false"].contains(&value.as_str()), "{}: {name} takes true or false", inv.origin);
            if value == "true" {
                argv.push(format!("--{long}"));
            }
        }
    }
    argv
}

fn check(inv: &Invocation) {
    let argv = command_line(inv);
    let cli = Cli::try_parse_from(&argv).unwrap_or_else(|e| panic!("{}: {argv:?}\n{e}", inv.origin));
    cli.identity().unwrap_or_else(|e| panic!("{}: {e}", inv.origin));
}

#[test]
fn every_deploy_command_line_and_variable_parses() {
    let (cmd, image_env) = dockerfile();
    let mut all = vec![Invocation { origin: "Dockerfile CMD".into(), args: cmd, env: image_env.clone(), strict: true }];
    let compose = compose(&image_env);
    let k8s = kubernetes(&image_env);
    // What the issue asks for is there.
    let roles = |invs: &[Invocation]| -> Vec<String> { invs.iter().map(|i| i.args[0].clone()).collect() };
    for role in ["replay", "learner", "evaluator", "actor"] {
        assert!(roles(&compose).contains(&role.to_owned()), "compose runs a {role}");
        assert!(roles(&k8s).contains(&role.to_owned()), "kubernetes runs a {role}");
    }
    assert_eq!(roles(&compose).iter().filter(|r| *r == "replay").count(), 2, "two replay shards in compose");
    all.extend(compose);
    all.extend(k8s);
    for inv in &all {
        check(inv);
    }
    assert!(all.len() >= 10, "{} invocations read", all.len());
}

#[test]
fn the_check_refuses_what_the_binary_would() {
    let inv = |args: &[&str], env: &[(&str, &str)]| Invocation {
        origin: "test".into(),
        args: args.iter().map(|s| s.to_string()).collect(),
        env: env.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
        strict: true,
    };
    let fails = |i: Invocation| std::panic::catch_unwind(|| check(&i)).is_err();
    assert!(!fails(inv(&["replay"], &[("GENEPI_REPLAY_LISTEN", "0.0.0.0:50051")])));
    assert!(fails(inv(&["replay", "--no-such-flag"], &[])));
    assert!(fails(inv(&["replay"], &[("GENEPI_REPLAY_LISTEN", "not an address")])));
    assert!(fails(inv(&["replay"], &[("GENEPI_LEARNER", "http://x:1")])), "the replay reads no GENEPI_LEARNER");
    assert!(fails(inv(&["actor"], &[])), "an actor needs --learner and --replay");
    assert!(fails(inv(&["nonsense"], &[])));
}
