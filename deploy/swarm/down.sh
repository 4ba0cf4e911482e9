#!/usr/bin/env bash
# Removes a stack that deploy/swarm/up.sh deployed: its services, network, secrets and volumes (the
# replay checkpoints and the learner's run folder go with them: copy them out first, docs/DEPLOY.md).
#
#   deploy/swarm/down.sh [--name STACK] [--keep-volumes] [--timeout-s S]
set -euo pipefail

stack=genepi
keep=0
timeout=120
die() { echo "down.sh: $*" >&2; exit 1; }
while [ $# -gt 0 ]; do
  case "$1" in
    --name) stack="$2"; shift 2 ;;
    --keep-volumes) keep=1; shift ;;
    --timeout-s) timeout="$2"; shift 2 ;;
    -h|--help) sed -n '2,5p' "$0"; exit 0 ;;
    *) die "unknown argument $1 (--name STACK, --keep-volumes, --timeout-s S)" ;;
  esac
done
command -v docker >/dev/null || die "docker is not installed"
label="label=com.docker.stack.namespace=$stack"

docker stack rm "$stack" >/dev/null 2>&1 || true
# `docker stack rm` returns before the tasks' containers are gone, and a volume in use cannot be removed.
end=$((SECONDS + timeout))
while [ -n "$(docker ps -aq --filter "$label")" ] || [ -n "$(docker network ls -q --filter "$label")" ]; do
  if [ $SECONDS -ge $end ]; then
    echo "down.sh: containers or networks of $stack are still there after ${timeout} s:" >&2
    docker ps -a --filter "$label" --format '{{.Names}} {{.Status}}' >&2
    exit 1
  fi
  sleep 1
done
secrets=$(docker secret ls -q --filter "label=genepi.stack=$stack")
[ -z "$secrets" ] || docker secret rm $secrets >/dev/null
if [ $keep = 0 ]; then
  volumes=$(docker volume ls -q --filter "$label")
  [ -z "$volumes" ] || docker volume rm $volumes >/dev/null
fi
rm -f "${GENEPI_STATE_DIR:-$HOME/.local/state/genepi}/$stack/operator.token"
rmdir "${GENEPI_STATE_DIR:-$HOME/.local/state/genepi}/$stack" 2>/dev/null || true
echo "stack $stack removed$([ $keep = 1 ] && echo ', volumes kept' || true)"
