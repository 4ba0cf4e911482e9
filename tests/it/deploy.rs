//! The deploy files cannot drift from the binary: every command line and environment variable in
//! `deploy/` (Dockerfile, docker-compose.yml, Kubernetes manifests) goes through the CLI's own parser.
//! Environment variables must be ones the subcommand reads (clap `env`), and their values must parse.

use clap::{CommandFactory, Parser};
use genepi_cli::cli::Cli;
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

/// Compose `${VAR:-default}` (and `${VAR-default}`) interpolations become their default, others
/// (`${VAR}`, `${VAR:?message}`) a placeholder value.
fn interpolate(s: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find("${") {
        out.push_str(&rest[..i]);
        let end = rest[i..].find('}').map_or(rest.len(), |e| i + e + 1);
        let inner = &rest[i + 2..end.saturating_sub(1).max(i + 2)];
        let default = inner.split_once(":-").or_else(|| inner.split_once('-').filter(|(v, _)| !v.contains(':')));
        match default {
            Some((_, d)) if !inner.contains(":?") => out.push_str(d),
            _ => out.push_str("placeholder"),
        }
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

/// Merges a Compose overlay into `base` as Compose does for these keys: mappings key by key
/// (`environment`, `healthcheck`, services), anything else (`command`, lists) replaced.
fn merge(base: &mut Value, overlay: &Value) {
    match (base, overlay) {
        (Value::Mapping(b), Value::Mapping(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) if slot.is_mapping() && v.is_mapping() => merge(slot, v),
                    _ => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}

fn compose_file(name: &str) -> Value {
    let text = std::fs::read_to_string(deploy_dir().join(name)).unwrap();
    let mut doc: Value = serde_yaml::from_str(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
    doc.apply_merge().unwrap();
    if let Some(services) = doc.get_mut("services").and_then(Value::as_mapping_mut) {
        for (_, svc) in services.iter_mut() {
            svc.apply_merge().unwrap();
        }
    }
    doc
}

/// The Compose overlays of the container tests, each over the base file (`tls.yml` over the
/// converging run, as the tests use it).
const OVERLAYS: &[&[&str]] =
    &[&["test/converge.yml"], &["test/no-stop.yml"], &["test/soak.yml"], &["test/converge.yml", "test/tls.yml"]];

fn compose(image_env: &BTreeMap<String, String>, overlays: &[&str]) -> Vec<Invocation> {
    let mut doc = compose_file("docker-compose.yml");
    for o in overlays {
        merge(&mut doc, &compose_file(o));
    }
    let origin = std::iter::once("docker-compose.yml").chain(overlays.iter().copied()).collect::<Vec<_>>().join("+");
    services(&doc, &origin, image_env)
}

/// The Swarm stack file's services.
fn swarm(image_env: &BTreeMap<String, String>) -> Vec<Invocation> {
    services(&compose_file("swarm/stack.yml"), "swarm/stack.yml", image_env)
}

/// The invocations of a Compose-format file's services (Compose or a Swarm stack).
fn services(doc: &Value, origin: &str, image_env: &BTreeMap<String, String>) -> Vec<Invocation> {
    let services = doc["services"].as_mapping().expect("services");
    let mut out = Vec::new();
    for (name, svc) in services {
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
        assert_eq!(
            svc["image"].as_str().map(interpolate).as_deref(),
            Some("genepi:local"),
            "{origin} {name}: the image"
        );
        let args = strings(&svc["command"], &format!("{origin} {name}.command"));
        out.push(Invocation { origin: format!("{origin} {name}"), args, env: env.clone(), strict: true });
        if let Some(test) = svc.get("healthcheck").and_then(|h| h.get("test")) {
            let test = strings(test, &format!("{origin} {name}.healthcheck"));
            assert_eq!(test[..2], ["CMD", "/usr/local/bin/genepi"], "{name}: health checks run the binary");
            out.push(Invocation {
                origin: format!("{origin} {name} healthcheck"),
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
            if !["Deployment", "StatefulSet", "Job"].contains(&kind) {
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
    for overlays in OVERLAYS {
        all.extend(compose(&image_env, overlays));
    }
    let compose = compose(&image_env, &[]);
    let k8s = kubernetes(&image_env);
    let swarm = swarm(&image_env);
    // What the issue asks for is there.
    let roles = |invs: &[Invocation]| -> Vec<String> { invs.iter().map(|i| i.args[0].clone()).collect() };
    for role in ["replay", "learner", "evaluator", "actor"] {
        assert!(roles(&compose).contains(&role.to_owned()), "compose runs a {role}");
        assert!(roles(&k8s).contains(&role.to_owned()), "kubernetes runs a {role}");
        assert!(roles(&swarm).contains(&role.to_owned()), "the swarm stack runs a {role}");
    }
    assert_eq!(roles(&compose).iter().filter(|r| *r == "replay").count(), 2, "two replay shards in compose");
    assert_eq!(roles(&swarm).iter().filter(|r| *r == "replay").count(), 2, "two replay shards in the stack");
    all.extend(compose);
    all.extend(k8s);
    all.extend(swarm);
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

/// The instruction lines that describe the image at run time (user, paths, environment, health check,
/// entrypoint, command), after the last `FROM` of a Dockerfile's text.
fn runtime_lines(text: &str) -> Vec<String> {
    let runtime = text.rsplit("FROM ").next().unwrap();
    let keep = ["USER ", "WORKDIR ", "ENV ", "EXPOSE ", "HEALTHCHECK ", "ENTRYPOINT ", "CMD "];
    runtime.lines().filter(|l| keep.iter().any(|k| l.starts_with(k))).map(str::to_owned).collect()
}

#[test]
fn the_image_built_without_a_registry_behaves_as_the_dockerfiles() {
    // deploy/build-image.sh builds from the Dockerfile it prints: a root file system on no base image,
    // then deploy/Dockerfile's own runtime lines, so either image runs the same way.
    let out = std::process::Command::new("bash")
        .arg(deploy_dir().join("build-image.sh"))
        .arg("--print-dockerfile")
        .output()
        .expect("bash runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed = String::from_utf8(out.stdout).unwrap();
    assert!(printed.starts_with("FROM scratch\n"), "no base image to pull: {printed}");
    assert_eq!(printed.matches("FROM ").count(), 1, "one stage: {printed}");
    let dockerfile = std::fs::read_to_string(deploy_dir().join("Dockerfile")).unwrap();
    let (a, b) = (runtime_lines(&printed), runtime_lines(&dockerfile));
    assert!(a.iter().any(|l| l.starts_with("HEALTHCHECK ")) && a.iter().any(|l| l.starts_with("USER 10001")), "{a:?}");
    assert_eq!(a, b, "build-image.sh and deploy/Dockerfile describe different images");
    // The image's health check is `genepi health` as the binary parses it.
    let hc = a.iter().find(|l| l.starts_with("HEALTHCHECK ")).unwrap();
    let cmd: Vec<String> = serde_json::from_str(hc.split(" CMD ").nth(1).expect("HEALTHCHECK ... CMD [..]")).unwrap();
    assert_eq!(cmd[0], "/usr/local/bin/genepi");
    Cli::try_parse_from(std::iter::once("genepi".to_owned()).chain(cmd[1..].iter().cloned())).unwrap();
}

/// A role's settings as clap sees them: every argument's values, by id, but for those that name a
/// host, a secret or an id (which differ between Compose and Kubernetes by design).
fn settings(inv: &Invocation) -> BTreeMap<String, Vec<String>> {
    let argv = command_line(inv);
    let m = Cli::command().try_get_matches_from(&argv).unwrap_or_else(|e| panic!("{}: {e}", inv.origin));
    let (_, sub) = m.subcommand().unwrap();
    // (The flag groups `ClientAccess` and `ServerAccess` list which access flags were given: a token
    // inline or from a file differs by design too.)
    let host_specific = [
        "replay",
        "learner",
        "id",
        "token",
        "token_file",
        "tokens_file",
        "tls_cert",
        "tls_key",
        "tls_ca",
        "ClientAccess",
        "ServerAccess",
    ];
    sub.ids()
        .filter(|id| !host_specific.contains(&id.as_str()))
        .filter_map(|id| {
            let raw = sub.get_raw(id.as_str())?;
            Some((id.to_string(), raw.map(|v| v.to_string_lossy().into_owned()).collect()))
        })
        .collect()
}

#[test]
fn compose_kubernetes_and_swarm_run_the_roles_with_the_same_settings() {
    let (_, image_env) = dockerfile();
    let compose = compose(&image_env, &[]);
    let k8s = kubernetes(&image_env);
    let swarm = swarm(&image_env);
    for role in ["replay", "learner", "evaluator", "actor"] {
        let pick = |invs: &[Invocation]| invs.iter().find(|i| i.strict && i.args[0] == role).cloned().unwrap();
        let (c, k, s) = (pick(&compose), pick(&k8s), pick(&swarm));
        assert_eq!(settings(&c), settings(&k), "{role}: {} and {} differ", c.origin, k.origin);
        assert_eq!(settings(&c), settings(&s), "{role}: {} and {} differ", c.origin, s.origin);
    }
}

#[test]
fn the_swarm_stack_keeps_its_tokens_in_secrets_and_rolls_actors_one_at_a_time() {
    let doc = compose_file("swarm/stack.yml");
    let services = doc["services"].as_mapping().unwrap();
    for (name, svc) in services {
        let name = name.as_str().unwrap();
        let env = svc["environment"].as_mapping().unwrap();
        for (k, v) in env {
            let k = k.as_str().unwrap();
            assert!(!k.contains("TOKEN") || k.ends_with("_FILE"), "{name}: token {k} in the environment");
            if k.ends_with("_FILE") && k.contains("TOKEN") {
                let target = v.as_str().unwrap().strip_prefix("/run/secrets/").expect("a secret's file");
                let secrets = svc["secrets"].as_sequence().expect("secrets");
                let s = secrets.iter().find(|s| s["target"].as_str() == Some(target)).expect("the secret it reads");
                assert_eq!(s["uid"].as_str(), Some("10001"), "{name}: owned by the image's user");
                assert!(doc["secrets"][s["source"].as_str().unwrap()]["external"].as_bool().unwrap(), "{name}");
            }
        }
        // Swarm's virtual IPs do not route without IPVS; DNS round robin works everywhere.
        assert_eq!(svc["deploy"]["endpoint_mode"].as_str(), Some("dnsrr"), "{name}");
    }
    let actor = &services["actor"]["deploy"];
    assert_eq!(actor["update_config"]["parallelism"].as_u64(), Some(1));
    assert_eq!(actor["update_config"]["order"].as_str(), Some("stop-first"));
    assert_eq!(services["learner"]["deploy"]["restart_policy"]["condition"].as_str(), Some("on-failure"));
    for shard in ["replay-0", "replay-1"] {
        let volumes = strings(&services[shard]["volumes"], shard);
        assert_eq!(volumes, [format!("{shard}:/data")], "{shard}: a volume of its own");
    }
}

#[test]
fn the_kubernetes_manifests_render() {
    // `kubectl kustomize` where the tool is installed (CI installs it when its package registry has
    // it); without it, the manifests are still parsed above.
    let out = match std::process::Command::new("kubectl").args(["kustomize"]).arg(deploy_dir().join("k8s")).output() {
        Ok(o) => o,
        Err(_) => return skipped("the_kubernetes_manifests_render", "kubectl is not installed"),
    };
    assert!(out.status.success(), "kubectl kustomize: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    let mut kinds: Vec<String> = serde_yaml::Deserializer::from_str(&text)
        .map(|d| Value::deserialize(d).unwrap()["kind"].as_str().unwrap_or_default().to_owned())
        .collect();
    kinds.sort();
    assert_eq!(
        kinds,
        ["Deployment", "Deployment", "Job", "PersistentVolumeClaim", "Service", "Service", "StatefulSet"]
    );
    // The kustomization's image replaces `genepi` in every workload.
    assert!(!text.contains("image: genepi\n"), "every image was rewritten by the kustomization");
}

/// Says on the process's stderr that a test skipped (the harness keeps a passing test's `eprintln!`).
fn skipped(test: &str, why: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr(), "deploy::{test}: skipped: {why}");
}

#[test]
fn the_kubernetes_manifests_pass_the_schemas_of_named_versions() {
    // deploy/test/k8s.py with the Python that has `kubernetes-validate` (.ci/run sets GENEPI_PYTHON to
    // its virtualenv's); it renders the kustomizations and checks every document strictly.
    let python = std::env::var("GENEPI_PYTHON").unwrap_or_else(|_| "python3".to_owned());
    let out = match std::process::Command::new(&python).arg(deploy_dir().join("test/k8s.py")).output() {
        Ok(o) => o,
        Err(e) => {
            return skipped("the_kubernetes_manifests_pass_the_schemas_of_named_versions", &format!("{python}: {e}"));
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "deploy/test/k8s.py:\n{stdout}{}", String::from_utf8_lossy(&out.stderr));
    if let Some(line) = stdout.lines().find(|l| l.contains("skipped:")) {
        let why = line.split_once("skipped: ").map_or(line, |(_, w)| w);
        skipped("the_kubernetes_manifests_pass_the_schemas_of_named_versions", why);
    }
    if !stdout.contains("manifests: skipped") {
        assert!(stdout.contains(", 0 failed"), "{stdout}");
    }
}
