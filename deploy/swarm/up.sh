#!/usr/bin/env bash
# Deploys genepi as a Docker Swarm stack (deploy/swarm/stack.yml) on a node that is a swarm manager,
# creating the tokens it needs as Docker secrets, and returns once every service runs.
#
#   deploy/swarm/up.sh [--name STACK] [--actors N] [--agents-per-actor K] [--learner-port PORT]
#                      [--image IMAGE] [--file OVERLAY.yml]... [--timeout-s S]
#
# Defaults: stack `genepi`, 2 actors of 5 agents, port 50052, image genepi:local (deploy/build-image.sh;
# no registry is asked: `--resolve-image never`). Each --file is merged over stack.yml as
# `docker stack deploy -c` merges files. The tokens are random: a TOML file of every role's token for
# the servers (`<stack>_tokens`), the actors' and the evaluator's own (`<stack>_actor_token`,
# `<stack>_evaluator_token`); they reach the tasks only as files in /run/secrets. The operator's token
# (for operator calls such as Replay.Checkpoint) is written to
# ${GENEPI_STATE_DIR:-~/.local/state/genepi}/<stack>/operator.token, readable by its owner only.
# deploy/swarm/down.sh removes the stack, its secrets and its volumes.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)

stack=genepi
actors=2
agents=5
port=50052
image=genepi:local
timeout=180
files=(-c "$here/stack.yml")
usage() { sed -n '2,16p' "$0"; }
die() { echo "up.sh: $*" >&2; exit 1; }
while [ $# -gt 0 ]; do
  case "$1" in
    --name) stack="$2"; shift 2 ;;
    --actors) actors="$2"; shift 2 ;;
    --agents-per-actor) agents="$2"; shift 2 ;;
    --learner-port) port="$2"; shift 2 ;;
    --image) image="$2"; shift 2 ;;
    --file) [ -f "$2" ] || die "--file $2: no such file"; files+=(-c "$(cd "$(dirname "$2")" && pwd)/$(basename "$2")"); shift 2 ;;
    --timeout-s) timeout="$2"; shift 2 ;;
    -h|--help) usage; exit 0 ;;
    *) usage >&2; die "unknown argument $1" ;;
  esac
done
[[ "$stack" =~ ^[a-zA-Z0-9][a-zA-Z0-9_.-]*$ ]] || die "--name $stack: letters, digits, '_', '.', '-' only"
[[ "$actors" =~ ^[0-9]+$ ]] || die "--actors $actors: expected a whole number"
[[ "$agents" =~ ^[1-9][0-9]*$ ]] || die "--agents-per-actor $agents: expected a whole number ≥ 1"
[[ "$port" =~ ^[1-9][0-9]*$ && "$port" -le 65535 ]] || die "--learner-port $port: expected a port 1..65535"
[[ "$timeout" =~ ^[1-9][0-9]*$ ]] || die "--timeout-s $timeout: expected a whole number of seconds"

command -v docker >/dev/null || die "docker is not installed"
state=$(docker info --format '{{.Swarm.LocalNodeState}} {{.Swarm.ControlAvailable}}' 2>/dev/null) || die "no Docker engine answers"
[ "$state" = "active true" ] || die "this node is not a swarm manager (docker info: $state); run 'docker swarm init' first (docs/DEPLOY.md)"
docker image inspect "$image" >/dev/null 2>&1 || die "image $image is not on this node; build it with deploy/build-image.sh (a multi-node swarm needs it on every node: docs/DEPLOY.md)"
if docker stack ls --format '{{.Name}}' | grep -qx "$stack"; then
  die "stack $stack is already deployed: scale it (docker service scale ${stack}_actor=N), update it (docker service update), or remove it with deploy/swarm/down.sh --name $stack"
fi

token() { od -An -tx1 -N16 /dev/urandom | tr -d ' \n'; }
secret() {  # name, content on stdin
  docker secret rm "$1" >/dev/null 2>&1 || true
  docker secret create --label "genepi.stack=$stack" "$1" - >/dev/null
}
actor=$(token) evaluator=$(token) learner=$(token) operator=$(token)
printf 'actor = "%s"\nevaluator = "%s"\nlearner = "%s"\noperator = "%s"\n' "$actor" "$evaluator" "$learner" "$operator" \
  | secret "${stack}_tokens"
printf '%s' "$actor" | secret "${stack}_actor_token"
printf '%s' "$evaluator" | secret "${stack}_evaluator_token"
dir="${GENEPI_STATE_DIR:-$HOME/.local/state/genepi}/$stack"
mkdir -p "$dir"
(umask 077 && printf '%s\n' "$operator" >"$dir/operator.token")

echo "deploying stack $stack: $actors actors of $agents agents, image $image, learner on port $port"
GENEPI_STACK="$stack" GENEPI_ACTORS="$actors" GENEPI_ACTOR_AGENTS="$agents" GENEPI_LEARNER_PORT="$port" \
  GENEPI_IMAGE="$image" docker stack deploy --detach=true --resolve-image never "${files[@]}" "$stack" >/dev/null

# Running: every service has its desired tasks running (a service of 0 replicas has nothing to wait for).
end=$((SECONDS + timeout))
while :; do
  pending=$(docker service ls --filter "label=com.docker.stack.namespace=$stack" --format '{{.Name}} {{.Replicas}}' \
    | awk '{ split($2, r, "/"); if (r[1] != r[2]) print $1 " " $2 }')
  [ -z "$pending" ] && break
  if [ $SECONDS -ge $end ]; then
    echo "up.sh: not every service runs after ${timeout} s:" >&2
    echo "$pending" >&2
    docker stack ps "$stack" --no-trunc --format '{{.Name}} {{.CurrentState}} {{.Error}}' | head -20 >&2
    exit 1
  fi
  sleep 1
done
docker service ls --filter "label=com.docker.stack.namespace=$stack" --format '{{.Name}} {{.Replicas}}'
echo "stack $stack is running; the learner answers on port $port (genepi status http://127.0.0.1:$port);"
echo "operator token: $dir/operator.token; remove everything with deploy/swarm/down.sh --name $stack"
