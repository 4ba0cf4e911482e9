# One host, every role in its own container: its own host name and address on the private network
# `genepi`, all from one image. Without a registry, build that image here first:
#   deploy/build-image.sh                                   # makes genepi:local (docs/DEPLOY.md)
#   export GENEPI_TOKEN=$(openssl rand -hex 16)
#   docker compose -f deploy/docker-compose.yml up --scale actor=2 --exit-code-from learner
# (`docker-compose` where Compose is the standalone v1 tool.) The learner stops by `genepi train`'s
# rule (qualified, or 10 minutes); `--exit-code-from learner` then stops the rest. Its run folder and
# summary.json are on the volume `learner` (docs/DEPLOY.md says how to read them). Each container
# serves Prometheus metrics on :9464 inside the network; the learner's Learner and Policy services are
# published on 127.0.0.1:50052 of the host.

x-genepi: &genepi
  image: ${GENEPI_IMAGE:-genepi:local}
  restart: unless-stopped
  networks: [genepi]
  stop_grace_period: 60s
  environment: &env
    # One token for every role; for role-scoped ones give the servers GENEPI_ACTOR_TOKEN etc.
    # (docs/DEPLOY.md) and each client its own role's token here.
    GENEPI_TOKEN: ${GENEPI_TOKEN:?set GENEPI_TOKEN, e.g. export GENEPI_TOKEN=$(openssl rand -hex 16)}
    GENEPI_LOG: ${GENEPI_LOG:-info}
    GENEPI_LOG_FORMAT: json
    GENEPI_METRICS_LISTEN: 0.0.0.0:9464
  # What the container serves, from its environment: the gRPC health service of a shard or the
  # learner, the metrics endpoint of an actor or the evaluator. Every role starts at once: each
  # waits for the ones it needs, reconnecting with backoff (waiting for health would add a check
  # interval to every start).
  healthcheck: &health
    test: ["CMD", "/usr/local/bin/genepi", "health"]
    interval: 3s
    timeout: 5s
    retries: 3

services:
  replay-0:
    <<: *genepi
    hostname: replay-0
    # One of 2 shards: the run's table split in two, as `genepi launch --shards 2` splits it; a
    # checkpoint every 30 s and at shutdown on its volume, restored when it starts again.
    command: ["replay", "--id", "replay-0", "--shards", "2", "--checkpoint-dir", "/data/checkpoint", "--checkpoint-interval-s", "30"]
    environment:
      <<: *env
      GENEPI_REPLAY_LISTEN: 0.0.0.0:50051
    volumes:
      - replay-0:/data

  replay-1:
    <<: *genepi
    hostname: replay-1
    command: ["replay", "--id", "replay-1", "--shards", "2", "--checkpoint-dir", "/data/checkpoint", "--checkpoint-interval-s", "30"]
    environment:
      <<: *env
      GENEPI_REPLAY_LISTEN: 0.0.0.0:50051
    volumes:
      - replay-1:/data

  learner:
    <<: *genepi
    hostname: learner
    # A learner that stops by its rule stays stopped; one that crashes or is killed comes back and
    # continues from its last checkpoint (--auto-resume: a fresh start while there is none).
    restart: on-failure
    command: ["learner", "--agents", "10", "--stop-on-qualification", "--checkpoint-dir", "/data/checkpoints", "--auto-resume", "--checkpoint-every-s", "30", "--out", "/data/run", "--quiet"]
    environment:
      <<: *env
      GENEPI_LEARNER_LISTEN: 0.0.0.0:50052
      GENEPI_REPLAY: http://replay-0:50051,http://replay-1:50051
    volumes:
      - learner:/data
    ports:
      - "127.0.0.1:${GENEPI_LEARNER_PORT:-50052}:50052"
    depends_on:
      replay-0:
        condition: service_started
      replay-1:
        condition: service_started

  evaluator:
    <<: *genepi
    hostname: evaluator
    command: ["evaluator", "--agents", "10", "--eval-every-s", "5"]
    environment:
      <<: *env
      GENEPI_LEARNER: http://learner:50052
    depends_on:
      learner:
        condition: service_started

  # Scale with --scale actor=N. Each replica drives GENEPI_ACTOR_AGENTS agents (5: two replicas drive
  # the run's 10) and names itself after its container's host name, which also seeds its roads and
  # noise, so replicas do not duplicate each other's data.
  actor:
    <<: *genepi
    command: ["actor"]
    environment:
      <<: *env
      GENEPI_LEARNER: http://learner:50052
      GENEPI_REPLAY: http://replay-0:50051,http://replay-1:50051
      GENEPI_ACTOR_AGENTS: ${GENEPI_ACTOR_AGENTS:-5}
      GENEPI_ACTOR_ID: "actor-{hostname}"
    depends_on:
      learner:
        condition: service_started

networks:
  genepi: {}

volumes:
  replay-0:
  replay-1:
  learner:
