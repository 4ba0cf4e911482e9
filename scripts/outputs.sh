#!/usr/bin/env bash
# Every command that prints or draws, run with one binary on one policy file and fixed seeds, its
# stdout, stderr and files in one folder: run it with two binaries and `diff -r` the folders to see what
# a change did to the output (timings and the folders' paths aside).
#
#     bash scripts/outputs.sh BIN POLICY OUT
#
# POLICY is a run's policy.safetensors; the run's summary.json and metrics.csv beside it make a bench
# folder for `genepi report`.
set -u
[ $# -eq 3 ] || { echo "usage: $0 BIN POLICY OUT"; exit 2; }
B=$1; P=$2; O=$3; RUN=$(dirname "$P")
rm -rf "$O"; mkdir -p "$O"
run() {
  local name=$1; shift
  "$B" "$@" > "$O/$name.stdout" 2> "$O/$name.stderr"
  echo "status $?" >> "$O/$name.stdout"
}
run eval-idm eval --checkpoint "$P" --scenario idm --episodes 2 --out "$O/eval-idm" --plot
run eval-queue eval --checkpoint "$P" --scenario queue --out "$O/eval-queue" --plot
run eval-heterogeneity eval --checkpoint "$P" --scenario heterogeneity --out "$O/eval-heterogeneity" --plot
run eval-genericity eval --checkpoint "$P" --scenario genericity --risk-thresholds 1.5,2.8,2.6,2.4,2.2 --out "$O/eval-genericity"
run eval-refused eval --checkpoint "$P" --scenario idm --risk-thresholds 1,2,3,4,5 --out "$O/eval-refused"
run eval-ring eval --checkpoint "$P" --scenario ring --seconds 60 --out "$O/eval-ring" --plot
run eval-platoon eval --checkpoint "$P" --scenario platoon --agents 4 --out "$O/eval-platoon" --plot
run drive-test drive-test --checkpoint "$P" --json "$O/drive-test.json" --plot "$O/drive-test"
run drive-test-idm drive-test --idm --probes-only
run traffic traffic --checkpoint "$P" --quick --out "$O/traffic" --plot
run sim sim --scenario idm --csv "$O/sim.csv" --plot "$O/sim.png"
# A bench folder of two runs (the run itself as `shared`, a copy as `individual`) for `genepi report`.
mkdir -p "$O/bench/shared" "$O/bench/individual"
cp "$RUN/summary.json" "$RUN/metrics.csv" "$O/bench/shared/"
cp "$RUN/metrics.csv" "$O/bench/individual/"
python3 -c 'import json, sys; s = json.load(open(sys.argv[1])); s.update(sharing="individual", seed=s["seed"] + 1); json.dump(s, open(sys.argv[2], "w"))' \
  "$RUN/summary.json" "$O/bench/individual/summary.json"
run report report --bench "$O/bench"
run health-no-target health
run health-bad-url health ftp://x:1
run health-down health http://127.0.0.1:1 --timeout-s 1
run status-down status http://127.0.0.1:1 --timeout-s 1
run bench-actor bench actor --agents 100 --seconds 0.3
echo "written to $O"
