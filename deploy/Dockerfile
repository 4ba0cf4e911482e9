# genepi: build the release binary, then ship it alone in a slim image as a non-root user.
#   docker build -f deploy/Dockerfile -t genepi .        (from the repository root)
#   docker run --rm genepi                               (trains on the embedded default)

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
# Logs as JSON lines for log collectors; override with GENEPI_LOG_FORMAT=text.
ENV GENEPI_LOG_FORMAT=json
ENTRYPOINT ["/usr/local/bin/genepi"]
CMD ["train", "--quiet", "--out", "/data/run"]
