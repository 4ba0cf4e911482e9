#!/usr/bin/env python3
"""genepi's learner step next to the JAX reference step, measured side by side in one command.

Runs, interleaved for --rounds rounds on the same machine:
  - the JAX peer (../shared/peers/jax-d4pg/bench.py) with the machine as it is ("two-threads") and
    pinned to core 0 with XLA's intra-op threads at 1 ("one-core"), exactly as its README says;
  - `genepi bench learner` pinned to core 0 with one learner thread, and free with two threads.
Prints the medians, the ratios against the targets (>= 1.2x JAX on one core, >= 1.5x JAX's two-thread
figure with both cores) and writes them as JSON (--json). Standard library only.

  python3 scripts/bench_learner_vs_jax.py --python ~/.venv-jax/bin/python --rounds 3
"""

import argparse
import json
import os
import re
import statistics
import subprocess
import sys

ONE_CORE_XLA = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def run(cmd, cwd=None, env=None):
    out = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({out.returncode}):\n{out.stderr[-2000:]}")
    return out.stdout


def jax_rate(py, peer, tag, pinned):
    env = dict(os.environ)
    cmd = [py, "bench.py", "--tag", tag]
    if pinned:
        env["XLA_FLAGS"] = ONE_CORE_XLA
        cmd = ["taskset", "-c", "0"] + cmd
    text = run(cmd, cwd=peer, env=env)
    m = re.search(r"learner step \(batch 64, device-resident batch\): median ([0-9.]+) ms.*=> ([0-9.]+) steps/s", text)
    if not m:
        sys.exit(f"no step rate in the JAX output:\n{text}")
    return float(m.group(2))


def genepi_rate(exe, threads, pinned, repeats):
    cmd = [exe, "bench", "learner", "--threads", str(threads), "--repeats", str(repeats)]
    if pinned:
        cmd = ["taskset", "-c", "0"] + cmd
    for line in run(cmd).splitlines():
        cols = line.split()
        if len(cols) >= 4 and cols[0] == "fused" and cols[1] == str(threads) and cols[2] == "64":
            return float(cols[3])
    sys.exit(f"no fused batch-64 row in `{' '.join(cmd)}`")


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--python", default=os.path.expanduser("~/.venv-jax/bin/python"), help="a Python with jax[cpu]")
    ap.add_argument("--peer", default=os.path.join(here, "..", "..", "shared", "peers", "jax-d4pg"))
    ap.add_argument("--genepi", default=os.path.join(here, "..", "target", "release", "genepi"))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=5, help="genepi's timed repeats per measurement")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args()
    if a.rounds < 1:
        sys.exit("--rounds must be at least 1")
    for path, what in [(a.python, "--python"), (os.path.join(a.peer, "bench.py"), "--peer"), (a.genepi, "--genepi")]:
        if not os.path.exists(path):
            sys.exit(f"{what}: {path} does not exist")
    version = run([a.python, "-c", "import jax; print(jax.__version__)"]).strip()
    rates = {"jax_two_threads": [], "jax_one_core": [], "genepi_one_core": [], "genepi_two_threads": []}
    for r in range(a.rounds):
        rates["jax_two_threads"].append(jax_rate(a.python, a.peer, "two-threads", False))
        rates["jax_one_core"].append(jax_rate(a.python, a.peer, "one-core", True))
        rates["genepi_one_core"].append(genepi_rate(a.genepi, 1, True, a.repeats))
        rates["genepi_two_threads"].append(genepi_rate(a.genepi, 2, False, a.repeats))
        print(f"round {r + 1}: " + ", ".join(f"{k} {v[-1]:.0f}" for k, v in rates.items()), flush=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    one = med["genepi_one_core"] / med["jax_one_core"]
    two = med["genepi_two_threads"] / med["jax_two_threads"]
    print(f"\nsteps/s, medians of {a.rounds} (JAX {version}):")
    for k, v in med.items():
        print(f"  {k:20} {v:6.0f}")
    print(f"one core:    genepi / JAX = {one:.2f}  (target >= 1.2: {'met' if one >= 1.2 else 'NOT met'})")
    print(f"both cores:  genepi (2 threads) / JAX (2 threads) = {two:.2f}  (target >= 1.5: {'met' if two >= 1.5 else 'NOT met'})")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"jax_version": version, "rounds": a.rounds, "steps_per_s": rates, "medians": med,
                       "ratio_one_core": one, "ratio_two_threads": two}, f, indent=2)
            f.write("\n")


if __name__ == "__main__":
    main()
