# Overlay: TLS between every container. GENEPI_CERTS is a folder with ca.pem and, for each server,
# NAME.pem and NAME.key (NAME: replay-0, replay-1, learner) valid for its host name and localhost;
# deploy/test/faults.py generates them for its TLS test (docs/DEPLOY.md shows the openssl commands).
x-certs: &certs
  - ${GENEPI_CERTS:?set GENEPI_CERTS to a folder of certificates}:/certs:ro

services:
  replay-0:
    environment:
      GENEPI_TLS_CERT: /certs/replay-0.pem
      GENEPI_TLS_KEY: /certs/replay-0.key
    volumes: *certs
    healthcheck:
      test: ["CMD", "/usr/local/bin/genepi", "health", "https://localhost:50051", "--tls-ca", "/certs/ca.pem"]
  replay-1:
    environment:
      GENEPI_TLS_CERT: /certs/replay-1.pem
      GENEPI_TLS_KEY: /certs/replay-1.key
    volumes: *certs
    healthcheck:
      test: ["CMD", "/usr/local/bin/genepi", "health", "https://localhost:50051", "--tls-ca", "/certs/ca.pem"]
  learner:
    environment:
      GENEPI_TLS_CERT: /certs/learner.pem
      GENEPI_TLS_KEY: /certs/learner.key
      GENEPI_TLS_CA: /certs/ca.pem
      GENEPI_REPLAY: https://replay-0:50051,https://replay-1:50051
    volumes: *certs
  evaluator:
    environment:
      GENEPI_TLS_CA: /certs/ca.pem
      GENEPI_LEARNER: https://learner:50052
    volumes: *certs
  actor:
    environment:
      GENEPI_TLS_CA: /certs/ca.pem
      GENEPI_LEARNER: https://learner:50052
      GENEPI_REPLAY: https://replay-0:50051,https://replay-1:50051
    volumes: *certs
