"""What the evaluator judges after a learner is killed and resumed under `genepi launch`.

Runs `genepi launch --actors 2 --shards 2 --no-stop --checkpoint-every-s C --seed S` for each seed, kills
the learner child with SIGKILL KILL_AT seconds after the start (launch restarts it from its last
checkpoint), and reads the run's metrics.csv: every evaluation round after the kill with the policy
version and learner step it judged and whether it passed. Reported per run: the step the learner died
at and the one it resumed from, the seconds from the kill to the last round that judged the dead life's
weights (a judged step beyond the learner's own at that row) and to the first passing round on the
resumed life's, and summary.json's convergence at the end.

    python3 scripts/resume.py --exe target/release/genepi --seeds 1,2,3 --out /tmp/resume [--json F]
"""

import argparse
import csv
import json
import os
import signal
import subprocess
import time

from rss import children, reading, stop


def learner_pid(launch_pid):
    return next((pid for pid in children(launch_pid) if (reading(pid) or ("",))[0] == "learner"), None)


def rows(folder):
    try:
        with open(os.path.join(folder, "metrics.csv")) as f:
            return list(csv.DictReader(f))
    except OSError:
        return []


def num(row, key):
    v = row.get(key, "")
    return float(v) if v not in ("", None) else None


def one_run(args, seed):
    out = os.path.join(args.out, f"seed-{seed}")
    cmd = [args.exe, "launch", "--actors", "2", "--shards", "2", "--no-stop", "--quiet", "--overwrite",
           "--checkpoint-every-s", str(args.checkpoint_every_s), "--seed", str(seed),
           "--max-minutes", str((args.kill_at + args.after) / 60 + 1), "--out", out]
    launch = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    start = time.time()
    try:
        while time.time() - start < args.kill_at:
            time.sleep(0.2)
        before = rows(out)
        pid = learner_pid(launch.pid)
        if pid is None:
            raise SystemExit(f"seed {seed}: no learner child to kill")
        os.kill(pid, signal.SIGKILL)
        killed = time.time()
        # Rows timed by the host clock when first seen (metrics.csv is flushed every second; a learner
        # of an older genepi restarts its own clock when it resumes).
        seen = []
        while time.time() - killed < args.after:
            time.sleep(0.5)
            now = rows(out)
            seen.extend(time.time() - killed for _ in range(len(now) - len(before) - len(seen)))
    finally:
        stop(launch)
    all_rows = rows(out)
    summary = None
    try:
        with open(os.path.join(out, "summary.json")) as f:
            summary = json.load(f)
    except (OSError, ValueError):
        pass
    rounds, last_stale, first_pass = [], None, None
    for r, t in zip(all_rows[len(before):], seen):
        if num(r, "eval/learner_step") is None:
            continue
        t = round(t, 1)
        judged, own = num(r, "eval/learner_step"), num(r, "learner_step")
        passed = r.get("eval/passed") in ("1", "true", "True")
        # Weights of a step the learner has not reached yet are the dead life's.
        stale = own is not None and judged > own
        rounds.append({"t_after_kill_s": t, "version": num(r, "eval/policy_version"), "judged_step": judged,
                       "learner_step": own, "passed": passed, "dead_life_weights": stale})
        if stale:
            last_stale = t
        elif passed and first_pass is None:
            first_pass = t
    return {"seed": seed, "dead_at_step": num(before[-1], "learner_step") if before else None,
            "resumed_at_step": next((num(r, "learner_step") for r in all_rows[len(before):]), None),
            "last_round_on_dead_weights_s": last_stale,
            "first_passing_round_on_other_weights_s": first_pass,
            "summary": {k: (summary or {}).get(k) for k in ("converged", "time_to_convergence_s", "steps_to_convergence")},
            "rounds": rounds}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--exe", default="target/release/genepi")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--kill-at", type=float, default=55.0, help="seconds after the start")
    ap.add_argument("--after", type=float, default=90.0, help="seconds watched after the kill")
    ap.add_argument("--checkpoint-every-s", type=float, default=30.0)
    ap.add_argument("--out", default="/tmp/resume")
    ap.add_argument("--json")
    args = ap.parse_args()
    results = []
    for seed in [int(s) for s in args.seeds.split(",")]:
        r = one_run(args, seed)
        results.append(r)
        print(json.dumps({k: v for k, v in r.items() if k != "rounds"}), flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"exe": args.exe, "kill_at_s": args.kill_at, "checkpoint_every_s": args.checkpoint_every_s,
                       "runs": results}, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    main()
