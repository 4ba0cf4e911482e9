#!/usr/bin/env python3
"""Figures of the qualified driver, per run of one or more `genepi bench convergence` folders.

For each run's `policy.safetensors` (the highest milestone it reached), with the safety envelope as trained
(`enveloped`) and without it (`raw`, `--envelope off`):
- the driving test: dangerous probes braked, monotonicity violations, free road, closed-loop collisions,
  the envelope's share of the cases' actions;
- the envelope's share of the policy's noise-free actions on the default road and on the paper's road
  (`genepi eval`, 5 episodes each);
- heterogeneity and genericity readings (the trained δ list, δ ~ U[2, 3], two ordered unseen lists): per
  follower the settled ER − δ, in band [δ − 0.3, δ + 0.1] and ordered as δ;
- the queue scenario: standstill gaps and start delays (median over the queue), trips done.

    python3 docs/results/qualified.py BENCH_DIR [BENCH_DIR ...] > qualified.md

`GENEPI` names the binary (default target/release/genepi). Nothing here is timed.
"""
import json, os, subprocess, sys

from readings import LISTS  # the δ lists read (docs/results/readings.py, beside this file)

G = os.environ.get("GENEPI", "target/release/genepi")
MODES = {"enveloped": [], "raw": ["--envelope", "off"]}


def run(cmd):
    return subprocess.run(cmd, capture_output=True, text=True)


def eval_out(policy, scenario, out, extra, deltas=None, episodes=1):
    cmd = [G, "eval", "--checkpoint", policy, "--scenario", scenario, "--seed", "9000001", "--out", out,
           "--episodes", str(episodes)] + extra
    if deltas:
        cmd += ["--risk-thresholds", deltas]
    done = run(cmd)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)}: {done.stderr}")
    return done.stdout


def envelope_share(stdout):
    for line in stdout.splitlines():
        if line.startswith("the safety envelope lowered"):
            return float(line.split()[4])
    return None


def median(xs):
    xs = sorted(x for x in xs if x is not None)
    return xs[len(xs) // 2] if xs else None


def main():
    drive, shares, readings, queues = [], [], [], []
    for bench in sys.argv[1:]:
        for name in sorted(os.listdir(bench)):
            d = os.path.join(bench, name)
            if not os.path.isfile(os.path.join(d, "summary.json")):
                continue
            policy = os.path.join(d, "policy.safetensors")
            summary = json.load(open(os.path.join(d, "summary.json")))
            which = next((m for m in ("qualified", "discriminated", "converged")
                          if os.path.isfile(os.path.join(d, f"policy-{m}.safetensors"))), "final")
            for mode, extra in MODES.items():
                report = os.path.join(d, f"drive-test-{mode}.json")
                run([G, "drive-test", "--checkpoint", policy, "--json", report] + extra)
                t = json.load(open(report))
                p = t["probes"]
                cases = sum(c["collisions"] + c["scripted_collisions"] for c in t["cases"])
                drive.append((name, which, mode, p["braked_share"], p["violation_share"], p["free_road_share"], cases,
                              t.get("envelope_share"), t["passed"]))
                if mode == "enveloped":
                    s = [envelope_share(eval_out(policy, sc, os.path.join(d, "eval", sc), extra, episodes=5))
                         for sc in ("default", "paper")]
                    shares.append((name, summary.get("envelope_share"), *s))
                for label, (scenario, deltas) in LISTS.items():
                    out = os.path.join(d, "readings", mode, label.replace(" ", "_").replace(",", ""))
                    eval_out(policy, scenario, out, extra, deltas)
                    rs = [r for r in json.load(open(os.path.join(out, "risk_readings.json"))) if r["agent"] != 0]
                    settled = [None if r["mean_risk"] is None else r["mean_risk"] - r["delta"] for r in rs]
                    band = all(x is not None and -0.3 <= x <= 0.1 for x in settled)
                    pairs = sorted(zip([r["delta"] for r in rs], [r["mean_risk"] for r in rs]))
                    ordered = all(a[1] is not None and b[1] is not None and b[1] > a[1] for a, b in zip(pairs, pairs[1:]))
                    readings.append((name, mode, label, settled, band, ordered))
                out = os.path.join(d, "queue", mode)
                eval_out(policy, "queue", out, extra)
                q = json.load(open(os.path.join(out, "queue_readings.json")))
                for entry in q:
                    gaps = [r["standstill_gap_m"] for r in entry["queue"]]
                    delays = [r["start_delay_s"] for r in entry["queue"]]
                    queues.append((name, mode, entry["driver"], len(gaps), median(gaps),
                                   max((x for x in delays if x is not None), default=None), median(delays)))
    f = lambda x, k=2: "-" if x is None else f"{x:.{k}f}"
    pct = lambda x: "-" if x is None else f"{100 * x:.2f} %"
    print("| run | policy | envelope | dangerous braked | monotonicity violations | free road | case collisions | envelope share in cases | verdict |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in drive:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {pct(r[3])} | {pct(r[4])} | {pct(r[5])} | {r[6]} | {pct(r[7])} | {'pass' if r[8] else 'fail'} |")
    print("\n| run | envelope share, training (noisy) | default road, noise-free | paper road, noise-free |")
    print("|---|---|---|---|")
    for r in shares:
        print(f"| {r[0]} | {pct(r[1])} | {f(r[2])} % | {f(r[3])} % |")
    print("\n| run | envelope | δ list | settled ER − δ (followers) | in band | ordered |")
    print("|---|---|---|---|---|---|")
    for r in readings:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {' '.join(f(x) for x in r[3])} | {'yes' if r[4] else 'no'} | {'yes' if r[5] else 'no'} |")
    for mode in MODES:
        for label in LISTS:
            rs = [r for r in readings if r[1] == mode and r[2] == label]
            both = sum(1 for r in rs if r[4] and r[5])
            print(f"\n{mode}, {label}: {sum(r[4] for r in rs)} of {len(rs)} in band, {sum(r[5] for r in rs)} ordered, {both} both")
    print("\n| run | envelope | driver | queued | standstill gap m, median | start delay s, max | median |")
    print("|---|---|---|---|---|---|---|")
    for r in queues:
        print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]} | {f(r[4])} | {f(r[5])} | {f(r[6])} |")


if __name__ == "__main__":
    main()
