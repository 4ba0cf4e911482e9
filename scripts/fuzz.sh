#!/usr/bin/env bash
# Runs every cargo-fuzz target for MINUTES minutes (default 10), JOBS at a time (default 2), on this
# machine's stable toolchain (RUSTC_BOOTSTRAP=1 lets it take the nightly flags cargo-fuzz passes).
# Corpora grow under fuzz/corpus/<target>/; crashes land in fuzz/artifacts/<target>/. Not run by CI.
#   bash scripts/fuzz.sh [MINUTES] [JOBS]
set -euo pipefail
cd "$(dirname "$0")/../fuzz"
minutes=${1:-10}
jobs=${2:-2}
command -v cargo-fuzz >/dev/null || cargo install cargo-fuzz --locked
export RUSTC_BOOTSTRAP=1
cargo fuzz build -O
targets=(requests observe policy_file replay_checkpoint learner_checkpoint)
mkdir -p logs
run() {
  local t=$1
  mkdir -p "corpus/$t"
  cargo fuzz run -O "$t" "corpus/$t" -- -max_total_time=$((minutes * 60)) -rss_limit_mb=2048 -print_final_stats=1 \
    >"logs/$t.log" 2>&1 && echo "$t: 0 crashes in $minutes min, corpus $(ls "corpus/$t" | wc -l) inputs" \
    || { echo "$t: FAILED (see fuzz/logs/$t.log, fuzz/artifacts/$t/)"; return 1; }
}
status=0
for ((i = 0; i < ${#targets[@]}; i += jobs)); do
  pids=()
  for t in "${targets[@]:i:jobs}"; do run "$t" & pids+=($!); done
  for p in "${pids[@]}"; do wait "$p" || status=1; done
done
exit $status
