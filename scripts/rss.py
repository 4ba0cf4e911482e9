"""Resident memory and page faults of every role of a `genepi launch` run.

Runs `genepi launch --actors 2 --shards 2 --no-stop` for SECONDS (environment variables given as
KEY=VALUE are added to the launch's, e.g. MIMALLOC_PURGE_DELAY=10), reads each child's resident memory and
minor page faults from /proc every 2 s, prints each role's highest and lowest reading per minute and its
page faults over the run, and writes every reading to OUT.json.

    python3 scripts/rss.py SECONDS OUT [KEY=VALUE ...] [--exe target/release/genepi]
"""

import json
import os
import signal
import subprocess
import sys
import time


def children(pid: int):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


def stop(launch: subprocess.Popen, within_s: float = 60) -> None:
    """Stops a `genepi launch` as Ctrl-C does (its children in order), killing it after `within_s`."""
    launch.send_signal(signal.SIGINT)
    try:
        launch.wait(timeout=within_s)
    except subprocess.TimeoutExpired:
        launch.kill()
        launch.wait()


def reading(pid: int):
    """(role, resident MiB, minor faults) of a launched child, None once it is gone."""
    try:
        with open(f"/proc/{pid}/cmdline") as f:
            cmd = f.read().split("\0")
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    role = cmd[1] if len(cmd) > 1 else "?"
    if "--id" in cmd:
        role += ":" + cmd[cmd.index("--id") + 1]
    # Fields after the command name: state is [0], minflt [7], rss (pages) [21].
    return role, int(stat[21]) * os.sysconf("SC_PAGE_SIZE") / 2**20, int(stat[7])


def main() -> int:
    args = sys.argv[1:]
    exe = "target/release/genepi"
    if "--exe" in args:
        i = args.index("--exe")
        exe = args[i + 1]
        del args[i : i + 2]
    seconds, out = float(args[0]), args[1]
    extra = dict(a.split("=", 1) for a in args[2:])
    launch = subprocess.Popen(
        [exe, "launch", "--actors", "2", "--shards", "2", "--no-stop", "--out", out, "--overwrite", "--quiet"],
        env=dict(os.environ, **extra), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    start, series = time.time(), {}
    try:
        while time.time() - start < seconds:
            time.sleep(2)
            for c in children(launch.pid):
                r = reading(c)
                if r:
                    series.setdefault(r[0], []).append((round(time.time() - start, 1), round(r[1], 1), r[2]))
    finally:
        stop(launch)
    for role, xs in sorted(series.items()):
        minutes = {}
        for t, rss, _ in xs:
            minutes.setdefault(int(t // 60), []).append(rss)
        peaks = [round(max(v)) for _, v in sorted(minutes.items())]
        troughs = [round(min(v)) for _, v in sorted(minutes.items())]
        print(f"{role:16} MiB per minute, highest {peaks} lowest {troughs}; page faults {xs[-1][2] - xs[0][2]}")
    with open(out + ".json", "w") as f:
        json.dump({"seconds": seconds, "env": extra, "readings": series}, f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
