# Docker Swarm: every role a service of its own on the overlay network `genepi`, from one image, the
# tokens as Docker secrets. Deploy it with deploy/swarm/up.sh (it creates the secrets and waits for
# the services), remove it with deploy/swarm/down.sh (docs/DEPLOY.md "Docker Swarm"). By hand:
#   docker stack deploy --resolve-image never -c deploy/swarm/stack.yml genepi
# after creating the external secrets named below (`<stack>_tokens`, `<stack>_actor_token`,
# `<stack>_evaluator_token`) with `docker secret create`.
#
# Every service resolves by DNS round robin to its tasks (`endpoint_mode: dnsrr`): gRPC clients hold
# long-lived connections to one task of a service, and a one-task service gains nothing from a virtual
# IP (on hosts without IPVS, such as these VMs, a virtual IP does not route at all). The learner's
# Learner and Policy services are published on port GENEPI_LEARNER_PORT (50052) of the node it runs on
# (`mode: host`: the ingress routing mesh needs a virtual IP).

x-genepi: &genepi
  image: ${GENEPI_IMAGE:-genepi:local}
  networks: [genepi]
  stop_grace_period: 60s
  # What the task serves, from its environment: the gRPC health service of a shard or the learner,
  # the metrics endpoint of an actor or the evaluator (`genepi health`).
  healthcheck:
    test: ["CMD", "/usr/local/bin/genepi", "health"]
    interval: 3s
    timeout: 5s
    retries: 3
    start_period: 10s

x-env: &env
  GENEPI_LOG: ${GENEPI_LOG:-info}
  GENEPI_LOG_FORMAT: json
  GENEPI_METRICS_LISTEN: 0.0.0.0:9464

# A server reads every role's token from the TOML secret `tokens`; a client reads its own role's token.
# Secrets are files in /run/secrets owned by the image's user, never environment variables.
x-server-secrets: &server-secrets
  - source: tokens
    target: tokens
    uid: "10001"
    gid: "10001"
    mode: 0400

# A shard stays up: restarted whatever ends it. With several nodes, pin each shard to the node that
# holds its volume (docs/DEPLOY.md): a volume is local to its node.
x-shard-deploy: &shard-deploy
  replicas: 1
  endpoint_mode: dnsrr
  restart_policy:
    condition: any
    delay: 2s
  update_config:
    order: stop-first

services:
  replay-0:
    <<: *genepi
    hostname: replay-0
    # One of 2 shards: the run's table split in two, as `genepi launch --shards 2` splits it; a
    # checkpoint every 30 s and at shutdown on its volume, restored when its task starts again.
    command: ["replay", "--id", "replay-0", "--shards", "2", "--checkpoint-dir", "/data/checkpoint", "--checkpoint-interval-s", "30"]
    environment:
      <<: *env
      GENEPI_REPLAY_LISTEN: 0.0.0.0:50051
      GENEPI_TOKENS_FILE: /run/secrets/tokens
    secrets: *server-secrets
    volumes:
      - replay-0:/data
    deploy: *shard-deploy

  replay-1:
    <<: *genepi
    hostname: replay-1
    command: ["replay", "--id", "replay-1", "--shards", "2", "--checkpoint-dir", "/data/checkpoint", "--checkpoint-interval-s", "30"]
    environment:
      <<: *env
      GENEPI_REPLAY_LISTEN: 0.0.0.0:50051
      GENEPI_TOKENS_FILE: /run/secrets/tokens
    secrets: *server-secrets
    volumes:
      - replay-1:/data
    deploy: *shard-deploy

  learner:
    <<: *genepi
    hostname: learner
    # A learner that stops by its rule (exit 0) stays stopped; one that crashes or is killed comes
    # back and continues from its last checkpoint (--auto-resume: a fresh start while there is none).
    command: ["learner", "--agents", "10", "--stop-on-qualification", "--checkpoint-dir", "/data/checkpoints", "--auto-resume", "--checkpoint-every-s", "30", "--out", "/data/run", "--quiet"]
    environment:
      <<: *env
      GENEPI_LEARNER_LISTEN: 0.0.0.0:50052
      GENEPI_REPLAY: http://replay-0:50051,http://replay-1:50051
      GENEPI_TOKENS_FILE: /run/secrets/tokens
    secrets: *server-secrets
    volumes:
      - learner:/data
    ports:
      - target: 50052
        published: ${GENEPI_LEARNER_PORT:-50052}
        protocol: tcp
        mode: host
    deploy:
      replicas: 1
      endpoint_mode: dnsrr
      restart_policy:
        condition: on-failure
        delay: 2s

  evaluator:
    <<: *genepi
    hostname: evaluator
    command: ["evaluator", "--agents", "10", "--eval-every-s", "5"]
    environment:
      <<: *env
      GENEPI_LEARNER: http://learner:50052
      GENEPI_TOKEN_FILE: /run/secrets/evaluator_token
    secrets:
      - source: evaluator_token
        target: evaluator_token
        uid: "10001"
        gid: "10001"
        mode: 0400
    deploy:
      replicas: 1
      endpoint_mode: dnsrr
      restart_policy:
        condition: any
        delay: 2s

  # GENEPI_ACTORS replicas (`docker service scale <stack>_actor=N` changes it), each driving
  # GENEPI_ACTOR_AGENTS agents (5: two replicas drive the run's 10) and named after its task slot
  # (actor-1, actor-2, ...), which also seeds its roads and noise. `docker service update` rolls them
  # one at a time, each stopped (its outbox sent or counted) before its successor starts.
  actor:
    <<: *genepi
    hostname: "actor-{{.Task.Slot}}"
    command: ["actor"]
    environment:
      <<: *env
      GENEPI_LEARNER: http://learner:50052
      GENEPI_REPLAY: http://replay-0:50051,http://replay-1:50051
      GENEPI_ACTOR_AGENTS: ${GENEPI_ACTOR_AGENTS:-5}
      GENEPI_ACTOR_ID: "{hostname}"
      GENEPI_TOKEN_FILE: /run/secrets/actor_token
    secrets:
      - source: actor_token
        target: actor_token
        uid: "10001"
        gid: "10001"
        mode: 0400
    deploy:
      replicas: ${GENEPI_ACTORS:-2}
      endpoint_mode: dnsrr
      restart_policy:
        condition: any
        delay: 2s
      update_config:
        parallelism: 1
        delay: 5s
        order: stop-first
        failure_action: pause
        monitor: 10s

networks:
  genepi:
    driver: overlay
    attachable: true

volumes:
  replay-0:
  replay-1:
  learner:

secrets:
  tokens:
    external: true
    name: ${GENEPI_STACK:-genepi}_tokens
  actor_token:
    external: true
    name: ${GENEPI_STACK:-genepi}_actor_token
  evaluator_token:
    external: true
    name: ${GENEPI_STACK:-genepi}_evaluator_token
