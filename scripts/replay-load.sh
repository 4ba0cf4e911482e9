#!/usr/bin/env bash
# The replay load figure: one `genepi replay` shard (capacity CAPACITY), loaded by `genepi bench
# replay-load` (STREAMS concurrent insert streams and HOSTILE never-read sample streams with the most
# prefetch allowed) for SECONDS seconds; the shard's resident memory sampled every second, next to the
# memory it planned for at start. Not run by CI.
#   bash scripts/replay-load.sh [STREAMS=1000] [SECONDS=60] [CAPACITY=1000000] [HOSTILE=8]
set -euo pipefail
cd "$(dirname "$0")/.."
streams=${1:-1000}; seconds=${2:-60}; capacity=${3:-1000000}; hostile=${4:-8}
exe=target/release/genepi
[ -x "$exe" ] || cargo build --release --locked
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$exe" replay --listen "127.0.0.1:$port" --capacity "$capacity" --min-size 1 --samples-per-insert 0 2>/tmp/replay-load-shard.log &
shard=$!
trap 'kill $shard 2>/dev/null || true' EXIT
for _ in $(seq 1 100); do (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null && break; sleep 0.1; done
peak=0; samples=()
(
  while kill -0 $shard 2>/dev/null; do
    awk '/VmRSS/ {print $2}' /proc/$shard/status 2>/dev/null
    sleep 1
  done
) > /tmp/replay-load-rss.txt &
sampler=$!
"$exe" bench replay-load --target "http://127.0.0.1:$port" --streams "$streams" --hostile "$hostile" --seconds "$seconds"
kill $sampler 2>/dev/null || true
peak=$(sort -n /tmp/replay-load-rss.txt | tail -1)
first=$(head -1 /tmp/replay-load-rss.txt)
echo "shard resident memory: start $((first / 1024)) MiB, peak $((peak / 1024)) MiB over $(wc -l < /tmp/replay-load-rss.txt) samples"
grep -o 'planned_mib=[0-9]* budget_mib=[0-9]*' /tmp/replay-load-shard.log | head -1 || true
