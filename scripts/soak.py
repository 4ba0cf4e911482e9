#!/usr/bin/env python3
"""Soak benchmark: a `genepi launch` run (2 shards, 2 actors) for MINUTES minutes with a `kill -9` every
FAULT_EVERY seconds, in turn an actor, a shard, the evaluator, the learner, but for a stretch in the
middle (minutes 0.4–0.7 of the run) where only actors and shards are killed, so that the learner and
the evaluator each live past 5 minutes once in a 30-minute soak; then the transitions reconciled by the
run's own accounting (`genepi audit`, accounting.json) and, as a cross-check, from every role's metrics,
and the resident memory of every role.

    python3 scripts/soak.py [--minutes 30] [--fault-every 60] [--out runs/soak] [--exe target/release/genepi]

Counting: every role serves Prometheus metrics (launch --metrics-base-port). The script scrapes every
role every 2 s and, just before it kills a process, once more; so a killed role's last counters are
known. Actors count the transitions shards acknowledged (`transitions_sent`) and those they dropped;
shards count what they stored (`inserted`), and a shard killed and restored from its checkpoint
restarts from the checkpoint's counters: the difference is what the kill lost. Reconciled:

    sent (all actor processes)  =  inserted (final, all shards) + lost in shard kills  ±  in flight

Faults come at the middle of each period (30 in the default 30 minutes). Writes soak.json into the run
folder and prints it; exits 1 when the launch did not end cleanly or the run's accounting leaves any
transition unexplained. Not run by CI (it takes MINUTES minutes).
"""

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request

from rss import reading, stop  # scripts/rss.py: a process's memory reading; stopping a launch

METRIC = re.compile(r"^([a-z_]+)(\{[^}]*\})? ([-+0-9.eE]+|NaN|[-+]Inf)$")


def scrape(port):
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=1) as r:
            text = r.read().decode()
    except OSError:
        return None
    out = {}
    for line in text.splitlines():
        m = METRIC.match(line)
        if m:
            out[m.group(1)] = out.get(m.group(1), 0.0) + float(m.group(3))
    return out


def children(launch_pid):
    """Role name -> pid of launch's live children (by their command lines)."""
    roles = {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            if ppid != launch_pid:
                continue
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                argv = f.read().decode(errors="replace").split("\0")
        except OSError:
            continue
        role = argv[1] if len(argv) > 1 else "?"
        if "--id" in argv:
            role = argv[argv.index("--id") + 1]
        roles[role] = int(pid)
    return roles


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--minutes", type=float, default=30)
    ap.add_argument("--fault-every", type=float, default=60)
    ap.add_argument("--out", default="runs/soak")
    ap.add_argument("--exe", default="target/release/genepi")
    ap.add_argument("--base-port", type=int, default=9700)
    args = ap.parse_args()
    actors, shards = 2, 2
    ports = {"learner": args.base_port, "evaluator": args.base_port + 1}
    for s in range(shards):
        ports[f"replay-{s}"] = args.base_port + 2 + s
    for k in range(actors):
        ports[f"actor-{k}"] = args.base_port + 2 + shards + k
    os.makedirs(args.out, exist_ok=True)
    log = open(os.path.join(args.out, "launch.log"), "w")
    cmd = [args.exe, "launch", "--actors", str(actors), "--shards", str(shards), "--no-stop", "--quiet",
           "--max-minutes", str(args.minutes + 5), "--max-restarts", "1000", "--checkpoint-every-s", "15",
           "--metrics-base-port", str(args.base_port), "--out", args.out]
    launch = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)
    start = time.time()
    last = {}            # role -> last scrape of its current process
    finished = {r: [] for r in ports}   # role -> last scrapes of its killed processes
    shard_lost = 0.0     # transitions a shard kill rolled back
    pending_at_kill = 0.0
    pending_restore = {}  # shard role -> inserted just before its kill
    rss = {r: [] for r in ports}        # role -> [(t, pid, MiB)]
    faults = []
    rotation = ["actor-{}", "replay-{}", "evaluator", "learner"]
    # Faults at the middle of each period: MINUTES × 60 / FAULT_EVERY of them (30 in the default 30
    # minutes), the last half a period before the end so that every role is back for the final counts.
    next_fault = start + args.fault_every / 2
    n = 0
    try:
        while time.time() - start < args.minutes * 60:
            time.sleep(2)
            now = time.time() - start
            kids = children(launch.pid)
            for role, port in ports.items():
                m = scrape(port)
                if m is None:
                    continue
                if role in pending_restore and "genepi_replay_inserted_total" in m:
                    shard_lost += max(0.0, pending_restore.pop(role) - m["genepi_replay_inserted_total"])
                last[role] = m
                if role in kids:
                    r = reading(kids[role])
                    if r is not None:
                        rss[role].append((now, kids[role], r[1]))
            # Judged by the fault's scheduled time, not the moment of the check (the loop wakes every 2 s).
            if time.time() >= next_fault and next_fault - start <= args.minutes * 60 - args.fault_every / 2:
                name = rotation[n % 4]
                # The middle stretch spares the learner and the evaluator (their memory after 5 minutes).
                if name in ("evaluator", "learner") and 0.4 <= now / (args.minutes * 60) < 0.7:
                    name = rotation[n % 2]
                role = name.format((n // 4) % 2) if "{}" in name else name
                n += 1
                next_fault += args.fault_every
                pid = kids.get(role)
                if pid is None:
                    faults.append({"t": now, "role": role, "killed": False})
                    continue
                final = scrape(ports[role]) or last.get(role, {})
                finished[role].append(final)
                if role.startswith("actor-"):
                    pending_at_kill += final.get("genepi_actor_pending_batches", 0.0)
                if role.startswith("replay-"):
                    pending_restore[role] = final.get("genepi_replay_inserted_total", 0.0)
                last.pop(role, None)
                os.kill(pid, signal.SIGKILL)
                faults.append({"t": round(now, 1), "role": role, "killed": True})
                print(f"[soak {now:7.1f}s] kill -9 {role} (pid {pid})", flush=True)
        # The end: final counters of everything alive, then a clean stop.
        for role, port in ports.items():
            m = scrape(port)
            if m is not None:
                last[role] = m
    finally:
        stop(launch)
    total = lambda role_prefix, key: sum(
        m.get(key, 0.0) for r in ports if r.startswith(role_prefix)
        for m in finished[r] + ([last[r]] if r in last else []))
    sent = total("actor-", "genepi_actor_transitions_sent_total")
    dropped = total("actor-", "genepi_actor_transitions_dropped_total")
    inserted_final = sum(last.get(r, {}).get("genepi_replay_inserted_total", 0.0) for r in ports if r.startswith("replay-"))
    size_final = sum(last.get(r, {}).get("genepi_replay_size", 0.0) for r in ports if r.startswith("replay-"))
    removed_final = sum(last.get(r, {}).get("genepi_replay_removed_total", 0.0) for r in ports if r.startswith("replay-"))
    duplicates = sum(last.get(r, {}).get("genepi_replay_duplicates_total", 0.0) for r in ports if r.startswith("replay-"))
    # A shard killed and not yet back at the end: what it held before the kill is counted as lost.
    unrestored = sum(pending_restore.values())
    unexplained = sent - (inserted_final + shard_lost + unrestored)
    growth = {}
    for role, series in rss.items():
        # Per process: memory from 5 min into its life (or its first minute, for processes the faults
        # end sooner) to its last sample.
        by_pid = {}
        for t, pid, mib in series:
            by_pid.setdefault(pid, []).append((t, mib))
        worst = None
        for pid, s in by_pid.items():
            t0 = s[0][0]
            warm = [x for x in s if x[0] - t0 >= min(300, 60)]
            if len(warm) >= 2:
                g = (warm[-1][1] - warm[0][1]) / warm[0][1]
                worst = g if worst is None else max(worst, g)
        longest = max(by_pid.values(), key=len) if by_pid else []
        late = [x for x in longest if x[0] - longest[0][0] >= 300] if longest else []
        # Peak to peak: the highest reading of the minute after 5 min of life against the highest of the
        # life's last minute (a process whose working set comes and goes, as the evaluator's checks do,
        # reads low or high by when it is sampled; a leak raises its peaks).
        first_minute = [m for t, m in late if t - late[0][0] < 60] if late else []
        last_minute = [m for t, m in late if late[-1][0] - t < 60] if late else []
        peak_growth = None
        if len(late) >= 2 and late[-1][0] - late[0][0] >= 120 and first_minute and last_minute:
            peak_growth = round((max(last_minute) - max(first_minute)) / max(first_minute), 4)
        growth[role] = {
            "processes": len(by_pid),
            "peak_mib": round(max((x[2] for x in series), default=0), 1),
            "last_mib": round(series[-1][2], 1) if series else None,
            "worst_growth_after_warmup": None if worst is None else round(worst, 4),
            "growth_after_5_min_longest": None if len(late) < 2 else round((late[-1][1] - late[0][1]) / late[0][1], 4),
            "peak_growth_after_5_min_longest": peak_growth,
            "life_s_longest": round(longest[-1][0] - longest[0][0]) if longest else None,
        }
    audit = subprocess.run([args.exe, "audit", args.out, "--json"], capture_output=True, text=True)
    try:
        ledger = json.loads(audit.stdout)["reconciliation"]
    except (json.JSONDecodeError, KeyError):
        ledger = {"error": audit.stderr.strip()}
    summary_path = os.path.join(args.out, "summary.json")
    summary = json.load(open(summary_path)) if os.path.exists(summary_path) else {}
    result = {
        "minutes": args.minutes,
        "faults": faults,
        "faults_injected": sum(f["killed"] for f in faults),
        "supervision": json.load(open(os.path.join(args.out, "supervision.json")))
        if os.path.exists(os.path.join(args.out, "supervision.json")) else None,
        # The run's own accounting: every actor life's account against the shards' per-writer holdings.
        "accounting": ledger,
        "transitions": {
            "sent_by_actors": sent,
            "dropped_by_actors": dropped,
            "pending_in_killed_actors_batches": pending_at_kill,
            "inserted_final": inserted_final,
            "size_final": size_final,
            "removed_final": removed_final,
            "inserted_equals_size_plus_removed": inserted_final == size_final + removed_final,
            "lost_in_shard_kills": shard_lost,
            "held_by_shards_not_back_at_the_end": unrestored,
            "duplicates_skipped": duplicates,
            "unexplained": unexplained,
            # A call in flight when its actor was killed may be stored without being acknowledged, and one
            # in flight at the end likewise: at most 1,024 transitions a call.
            "in_flight_bound": 1024 * (sum(1 for f in faults if f["killed"] and f["role"].startswith("actor-")) + actors),
            "reconciled": abs(unexplained) <= 1024 * (sum(1 for f in faults if f["killed"] and f["role"].startswith("actor-")) + actors),
        },
        "rss": growth,
        # Every reading: role -> [[t s, pid, MiB]].
        "rss_series": {r: [[round(t, 1), pid, round(m, 1)] for t, pid, m in v] for r, v in rss.items()},
        "learner_summary": {k: summary.get(k) for k in ["converged", "time_to_convergence_s", "learner_steps",
                                                         "last_mean_score", "last_collisions", "rounds", "stopped_by"]},
    }
    with open(os.path.join(args.out, "soak.json"), "w") as f:
        json.dump(result, f, indent=2)
    print(json.dumps(result, indent=2))
    # Fails when the launch did not end cleanly or the run's own accounting leaves anything unexplained.
    # `launch` answers the SIGINT that ends the soak with its learner's summary and status 0 (a binary
    # before fe17178 with "launch: interrupted" and status 1).
    with open(os.path.join(args.out, "launch.log")) as f:
        interrupted = "launch: interrupted" in f.read()
    ok = (launch.returncode == 0 or (launch.returncode == 1 and interrupted)) and ledger.get("unexplained") == 0
    if not ok:
        print(f"soak failed: launch exit {launch.returncode}, unexplained {ledger.get('unexplained', ledger)}", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
