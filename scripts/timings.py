#!/usr/bin/env python3
"""Summarises a cargo `--timings` report (target/cargo-timings/cargo-timing-*.html): wall time, CPU
time, how busy the cores were, the slowest units, and the critical path (the chain of units each of
which waited for the one before it), for docs/BENCHMARKS.md "Fresh clone".

    python3 scripts/timings.py [REPORT.html] [--top 15]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import re
import sys


def load(path: str) -> list[dict]:
    text = open(path, encoding="utf-8").read()
    m = re.search(r"const UNIT_DATA = (\[.*?\]);\n", text, re.S)
    if not m:
        sys.exit(f"{path}: no UNIT_DATA (not a cargo --timings report?)")
    return json.loads(m.group(1))


def label(u: dict) -> str:
    t = u["target"].strip()
    return f"{u['name']}{' ' + t if t else ''}"


def rmeta_done(u: dict) -> float:
    """When dependents that need only metadata could start (pipelining)."""
    for s in u.get("sections") or []:
        if s[0] == "frontend":
            return u["start"] + s[1]["end"]
    return u["start"] + u["duration"]


def critical_path(units: list[dict]) -> list[dict]:
    by_i = {u["i"]: u for u in units}
    unblocked_by: dict[int, list[tuple[float, int]]] = {}
    for u in units:
        for j in u.get("unblocked_units", []):
            unblocked_by.setdefault(j, []).append((u["start"] + u["duration"], u["i"]))
        for j in u.get("unblocked_rmeta_units", []):
            unblocked_by.setdefault(j, []).append((rmeta_done(u), u["i"]))
    last = max(units, key=lambda u: u["start"] + u["duration"])
    path = [last]
    while True:
        u = path[-1]
        if u["i"] in unblocked_by:
            path.append(by_i[max(unblocked_by[u["i"]])[1]])
            continue
        # Ready earlier but waiting for a free core: the unit whose end gave it one.
        before = [v for v in units if v["start"] + v["duration"] <= u["start"] + 0.05 and v["i"] != u["i"]]
        if not before or u["start"] < 0.5:
            break
        path.append(max(before, key=lambda v: v["start"] + v["duration"]))
    return path[::-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("report", nargs="?")
    ap.add_argument("--top", type=int, default=15)
    a = ap.parse_args()
    path = a.report or max(glob.glob("target/cargo-timings/cargo-timing-*.html"), key=os.path.getmtime, default=None)
    if not path:
        sys.exit("no report: run cargo with --timings first, or name one")
    units = load(path)
    wall = max(u["start"] + u["duration"] for u in units)
    cpu = sum(u["duration"] for u in units)
    print(f"{path}\n{len(units)} units, {wall:.0f} s wall, {cpu:.0f} s of unit time ({cpu / wall:.2f} units at once on average)")
    print(f"\nslowest {a.top} units:")
    for u in sorted(units, key=lambda u: -u["duration"])[: a.top]:
        print(f"  {u['duration']:6.1f} s  {label(u)} {u['version']} (from {u['start']:.0f} s)")
    print("\ncritical path (start, duration; a unit that waited for a core counts the one that freed it):")
    for u in critical_path(units):
        if u["duration"] >= 2.0:
            print(f"  {u['start']:6.1f} s  {u['duration']:6.1f} s  {label(u)}")
    ours = [u for u in units if u["name"].startswith("genepi")]
    print(f"\nthe project's own units: {len(ours)}, {sum(u['duration'] for u in ours):.0f} s of unit time")


if __name__ == "__main__":
    main()
