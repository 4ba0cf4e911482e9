//! `genepi traffic` and `genepi eval --scenario ring|platoon` end to end, through the binary: files,
//! their columns, determinism, the lane invariants in what is written, and refusals that name the flag.

use crate::common::{genepi, ok, policy_file};
use std::path::Path;
use std::process::Output;

fn rows(path: &Path) -> (String, Vec<Vec<String>>) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().to_owned();
    (header, lines.map(|l| l.split(',').map(str::to_owned).collect()).collect())
}

#[test]
fn traffic_measures_a_policy_beside_idm_and_is_deterministic() {
    let dir = tempfile::tempdir().unwrap();
    let policy = policy_file(dir.path());
    let run = |name: &str| {
        let out = dir.path().join(name);
        let o = out.to_str().unwrap();
        let stdout = ok(genepi(&[
            "traffic",
            "--checkpoint",
            &policy,
            "--quick",
            "--populations",
            "mixed,delta=2",
            "--out",
            o,
            "--plot",
        ]));
        (out, stdout)
    };
    let (a, stdout) = run("a");
    for section in ["## String stability", "## Fundamental diagram", "## Ring-road experiment", "## Headways"] {
        assert!(stdout.contains(section), "{section} in\n{stdout}");
    }
    assert!(stdout.contains("IDM, closed form"));
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("traffic.json")).unwrap()).unwrap();
    let reports = json["reports"].as_array().unwrap();
    assert_eq!(reports.len(), 3, "the policy × two populations, IDM (which ignores δ) once");
    assert!(reports[0]["driver"].as_str().unwrap().starts_with("policy"));
    assert_eq!((&reports[2]["driver"], &reports[2]["population"]), (&"idm".into(), &"mixed".into()));
    assert_eq!(reports[1]["population"], "delta=2");
    let (header, diagram) = rows(&a.join("diagram.csv"));
    assert_eq!(header, "driver,population,density_per_km,vehicles,flow_per_h,mean_speed,speed_spread,collisions");
    assert_eq!(diagram.len(), 3 * 4, "4 densities each");
    for r in &diagram {
        // On a ring the flow is the density times the mean speed.
        let (k, q, v): (f32, f32, f32) = (r[2].parse().unwrap(), r[4].parse().unwrap(), r[5].parse().unwrap());
        assert!((q - 3.6 * k * v).abs() <= 0.1 + 1e-3 * q, "{r:?}");
    }
    let (_, string) = rows(&a.join("string.csv"));
    assert_eq!(string.len(), 3 * 2, "one amplitude, two frequencies each");
    for png in
        ["diagram.png", "diagram-speed.png", "string-3.png", "headway.png", "jerk.png", "ring-idm-mixed-22x230.png"]
    {
        assert_eq!(&std::fs::read(a.join(png)).unwrap()[1..4], b"PNG", "{png}");
    }
    // The same seed measures the same numbers.
    let (b, _) = run("b");
    for csv in ["diagram.csv", "string.csv", "waves.csv", "ring-samples.csv"] {
        assert_eq!(std::fs::read(a.join(csv)).unwrap(), std::fs::read(b.join(csv)).unwrap(), "{csv}");
    }
}

#[test]
fn eval_drives_a_ring_and_a_platoon_with_the_policy_and_idm() {
    let dir = tempfile::tempdir().unwrap();
    let policy = policy_file(dir.path());
    let ring = dir.path().join("ring");
    let stdout = ok(genepi(&[
        "eval",
        "--checkpoint",
        &policy,
        "--scenario",
        "ring",
        "--agents",
        "12",
        "--ring-length",
        "150",
        "--seconds",
        "60",
        "--out",
        ring.to_str().unwrap(),
        "--plot",
    ]));
    assert!(stdout.contains("12 vehicles on 150 m"), "{stdout}");
    let (header, r) = rows(&ring.join("trajectories.csv"));
    assert_eq!(header, "driver,t,vehicle,position,odometer,v,a,gap,desired_speed,delta,scripted");
    for driver in ["policy", "idm"] {
        let mine: Vec<&Vec<String>> = r.iter().filter(|x| x[0] == driver).collect();
        assert_eq!(mine.len(), 12 * 120, "{driver}: every vehicle at every decision");
        // The gaps and vehicles fill the ring at every decision.
        for t in mine.chunks(12) {
            let sum: f32 = t.iter().map(|x| x[7].parse::<f32>().unwrap() + 5.0).sum();
            assert!((sum - 150.0).abs() < 0.05, "{driver} at {}: {sum}", t[0][1]);
        }
    }
    assert_eq!(&std::fs::read(ring.join("policy-time-space.png")).unwrap()[1..4], b"PNG");
    let platoon = dir.path().join("platoon");
    ok(genepi(&[
        "eval",
        "--checkpoint",
        &policy,
        "--scenario",
        "platoon",
        "--agents",
        "4",
        "--amplitude",
        "2",
        "--frequency",
        "0.1",
        "--out",
        platoon.to_str().unwrap(),
    ]));
    let (_, r) = rows(&platoon.join("trajectories.csv"));
    let profile = genepi_traffic::StringConfig { followers: 4, ..Default::default() }.platoon(2.0, 0.1);
    let head: Vec<&Vec<String>> = r.iter().filter(|x| x[0] == "idm" && x[2] == "0").collect();
    assert!(!head.is_empty() && head.iter().all(|x| x[10] == "1"));
    for x in head {
        let (t, v): (f64, f32) = (x[1].parse().unwrap(), x[5].parse().unwrap());
        assert!((v - profile.head_speed(t)).abs() < 2e-3, "the head follows its profile at {t}: {v}");
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(platoon.join("lane.json")).unwrap()).unwrap();
    assert_eq!(json[1]["platoon"]["ratios"].as_array().unwrap().len(), 4);
}

#[test]
fn traffic_refuses_what_it_cannot_measure_naming_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().to_str().unwrap();
    let err = |out: Output| {
        assert!(!out.status.success());
        String::from_utf8(out.stderr).unwrap()
    };
    let e = err(genepi(&["traffic", "--no-idm", "--out", o]));
    assert!(e.contains("nothing to measure"), "{e}");
    let e = err(genepi(&["traffic", "--populations", "delta=-1", "--out", o]));
    assert!(e.contains("--populations") && e.contains("positive"), "{e}");
    let plan = dir.path().join("plan.toml");
    std::fs::write(&plan, "[diagram]\ndensities_per_km = []\n").unwrap();
    let e = err(genepi(&["traffic", "--plan", plan.to_str().unwrap(), "--out", o]));
    assert!(e.contains("diagram.densities_per_km"), "{e}");
    std::fs::write(&plan, "[diagram]\ndensity = [1.0]\n").unwrap();
    let e = err(genepi(&["traffic", "--plan", plan.to_str().unwrap(), "--out", o]));
    assert!(e.contains("density"), "{e}");
    let e = err(genepi(&["eval", "--checkpoint", "nope.safetensors", "--scenario", "rings", "--out", o]));
    assert!(e.contains("ring or platoon"), "{e}");
}
