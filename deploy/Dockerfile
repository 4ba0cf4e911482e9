# genepi: build the release binary, then ship it alone in a slim image as a non-root user.
# For machines that can pull `rust` and `debian` images; without a registry use deploy/build-image.sh.
#   docker build -f deploy/Dockerfile -t genepi:local .  (from the repository root)
#   docker run --rm genepi:local                         (trains on the embedded default)

FROM rust:1-bookworm AS build
WORKDIR /src
# No protoc needed: the protos are compiled by protox in build.rs.
COPY . .
RUN cargo build --release --locked --bin genepi \
    && cp target/release/genepi /genepi \
    && strip /genepi

FROM debian:bookworm-slim
RUN useradd --system --uid 10001 --home-dir /data --shell /usr/sbin/nologin genepi \
    && mkdir -p /data \
    && chown genepi:genepi /data
COPY --from=build /genepi /usr/local/bin/genepi
USER 10001:10001
WORKDIR /data
# Logs as JSON lines for log collectors (override with GENEPI_LOG_FORMAT=text); every role serves its
# metrics on :9464, and `genepi health` checks whatever the container serves (docs/DEPLOY.md).
# deploy/build-image.sh builds its registry-free image with these lines, from USER on.
ENV GENEPI_LOG_FORMAT=json
ENV GENEPI_METRICS_LISTEN=0.0.0.0:9464
EXPOSE 9464
HEALTHCHECK --interval=10s --timeout=5s --retries=3 CMD ["/usr/local/bin/genepi", "health"]
ENTRYPOINT ["/usr/local/bin/genepi"]
CMD ["train", "--quiet", "--out", "/data/run"]
