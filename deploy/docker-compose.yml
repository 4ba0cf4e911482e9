# One host, every role in its own container, same binary and flags as on Kubernetes.
#   export GENEPI_TOKEN=$(openssl rand -hex 16)
#   docker compose -f deploy/docker-compose.yml up --build --scale actor=4
# Metrics: each container serves Prometheus text on :9464/metrics (docs/METRICS.md); the learner's is
# published on localhost:9464 and its Policy service on localhost:50052.

x-genepi: &genepi
  image: genepi:latest
  restart: unless-stopped
  environment: &env
    GENEPI_TOKEN: ${GENEPI_TOKEN:?set GENEPI_TOKEN, e.g. export GENEPI_TOKEN=$(openssl rand -hex 16)}
    GENEPI_LOG: info
    GENEPI_LOG_FORMAT: json
    GENEPI_METRICS_LISTEN: 0.0.0.0:9464

services:
  replay-0:
    <<: *genepi
    build:
      context: ..
      dockerfile: deploy/Dockerfile
    command: ["replay", "--id", "replay-0", "--checkpoint-dir", "/data/replay-0", "--checkpoint-interval-s", "300"]
    environment:
      <<: *env
      GENEPI_REPLAY_LISTEN: 0.0.0.0:50051
    volumes:
      - checkpoints:/data
    healthcheck:
      test: ["CMD", "/usr/local/bin/genepi", "health", "http://127.0.0.1:50051"]
      interval: 10s
      timeout: 5s
      retries: 3

  replay-1:
    <<: *genepi
    command: ["replay", "--id", "replay-1", "--checkpoint-dir", "/data/replay-1", "--checkpoint-interval-s", "300"]
    environment:
      <<: *env
      GENEPI_REPLAY_LISTEN: 0.0.0.0:50051
    volumes:
      - checkpoints:/data
    depends_on:
      replay-0:
        condition: service_started
    healthcheck:
      test: ["CMD", "/usr/local/bin/genepi", "health", "http://127.0.0.1:50051"]
      interval: 10s
      timeout: 5s
      retries: 3

  learner:
    <<: *genepi
    # A restarted learner continues from /data/checkpoints (a fresh start when there is none yet).
    command: ["learner", "--agents", "10", "--no-stop", "--max-minutes", "600", "--resume", "/data/checkpoints", "--out", "/data/run", "--quiet"]
    environment:
      <<: *env
      GENEPI_LEARNER_LISTEN: 0.0.0.0:50052
      GENEPI_REPLAY: http://replay-0:50051,http://replay-1:50051
    volumes:
      - checkpoints:/data
    ports:
      - "127.0.0.1:50052:50052"
      - "127.0.0.1:9464:9464"
    depends_on:
      replay-0:
        condition: service_healthy
      replay-1:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/usr/local/bin/genepi", "health", "http://127.0.0.1:50052"]
      interval: 10s
      timeout: 5s
      retries: 3

  evaluator:
    <<: *genepi
    command: ["evaluator", "--agents", "10", "--eval-every-s", "5"]
    environment:
      <<: *env
      GENEPI_LEARNER: http://learner:50052
    depends_on:
      learner:
        condition: service_healthy

  # Scale with --scale actor=N; each replica names itself after its container's host name, which also
  # seeds its roads and noise.
  actor:
    <<: *genepi
    command: ["actor", "--agents", "10", "--sigma", "0.3"]
    environment:
      <<: *env
      GENEPI_LEARNER: http://learner:50052
      GENEPI_REPLAY: http://replay-0:50051,http://replay-1:50051
      GENEPI_ACTOR_ID: "actor-{hostname}"
    depends_on:
      learner:
        condition: service_healthy

volumes:
  checkpoints:
