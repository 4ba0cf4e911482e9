#!/usr/bin/env python3
"""Heterogeneity and genericity readings of every run of a `genepi bench convergence` folder.

For each run: the policy that passed the furthest milestone (qualified, else discriminated, else the final
weights), driven by `genepi eval` on the heterogeneity road with the trained δ list, with δ ~ U[2, 3]
(genericity) and with two fixed ordered unseen lists; per follower the settled ER (mean over its last 60
decisions with a leader) and the peak ER, minus δ; whether every follower lies in [δ − 0.3, δ + 0.1] and
the followers are ordered as their δ. Also the driving test of that policy.

    python3 docs/results/readings.py BENCH_DIR [BENCH_DIR ...] > readings.md
"""
import json, os, subprocess, sys

G = os.environ.get("GENEPI", "target/release/genepi")
LISTS = {
    "trained δ": ("heterogeneity", None),
    "δ ~ U[2, 3]": ("genericity", None),
    "unseen 2.9, 2.6, 2.3, 2.1": ("heterogeneity", "1.5,2.9,2.6,2.3,2.1"),
    "unseen 2.1, 2.3, 2.6, 2.9": ("heterogeneity", "1.5,2.1,2.3,2.6,2.9"),
}


def policy_of(run):
    for m in ("qualified", "discriminated"):
        p = os.path.join(run, f"policy-{m}.safetensors")
        if os.path.exists(p):
            return m, p
    return "final", os.path.join(run, "policy.safetensors")


def readings(policy, scenario, deltas, out):
    cmd = [G, "eval", "--checkpoint", policy, "--scenario", scenario, "--seed", "9000001", "--out", out]
    if deltas:
        cmd += ["--risk-thresholds", deltas]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rs = json.load(open(os.path.join(out, "risk_readings.json")))
    return [r for r in rs if r["agent"] != 0]  # the leader has no leader


def main():
    rows = []
    for bench in sys.argv[1:]:
        for run in sorted(os.listdir(bench)):
            d = os.path.join(bench, run)
            if not os.path.isfile(os.path.join(d, "summary.json")):
                continue
            which, policy = policy_of(d)
            report = os.path.join(d, "drive-test.json")
            subprocess.run([G, "drive-test", "--checkpoint", policy, "--json", report],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            t = json.load(open(report))
            cases = sum(c["collisions"] + c["scripted_collisions"] for c in t["cases"])
            print(f"| {run} | {which} | {100*t['probes']['braked_share']:.2f} % | "
                  f"{100*t['probes']['violation_share']:.2f} % | {100*t['probes']['free_road_share']:.1f} % | "
                  f"{cases} | {'pass' if t['passed'] else 'fail'} |", file=sys.stderr)
            for name, (scenario, deltas) in LISTS.items():
                rs = readings(policy, scenario, deltas, os.path.join(d, "readings", name.replace(" ", "_")))
                settled = [None if r["mean_risk"] is None else r["mean_risk"] - r["delta"] for r in rs]
                peak = [None if r["peak_risk"] is None else r["peak_risk"] - r["delta"] for r in rs]
                band = all(s is not None and -0.3 <= s <= 0.1 for s in settled)
                pairs = sorted((r["delta"], r["mean_risk"]) for r in rs if r["mean_risk"] is not None)
                ordered = len(pairs) == len(rs) and all(b[1] > a[1] for a, b in zip(pairs, pairs[1:]))
                f = lambda xs: " ".join("-" if x is None else f"{x:+.2f}" for x in xs)
                rows.append((run, which, name, f(settled), f(peak), band, ordered))
    print("| run | policy | δ list | settled ER − δ (followers) | peak ER − δ | in band | ordered |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {r[4]} | {'yes' if r[5] else 'no'} | {'yes' if r[6] else 'no'} |")
    for name in LISTS:
        sel = [r for r in rows if r[2] == name]
        print(f"\n{name}: {sum(r[5] for r in sel)} of {len(sel)} in band, {sum(r[6] for r in sel)} of {len(sel)} ordered, "
              f"{sum(r[5] and r[6] for r in sel)} both")


if __name__ == "__main__":
    main()
