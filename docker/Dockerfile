# collic: multi-stage build. The builder compiles the release binary; the
# runtime is debian-slim with the binary, the bundled models/ and a non-root
# user. Build from the repository root:
#   docker build -f docker/Dockerfile -t collic .
# The same image runs the API (`collic serve`) and the workers (`collic worker`).

# ---- builder ------------------------------------------------------------
FROM rust:1.94-slim-bookworm AS builder
WORKDIR /src
# sqlx's SQLite is bundled (compiled from C): a C compiler is in the image.
COPY Cargo.toml Cargo.lock ./
COPY crates ./crates
COPY migrations ./migrations
COPY api ./api
COPY models ./models
RUN cargo build --release --locked -p collic \
 && strip target/release/collic

# ---- runtime ------------------------------------------------------------
FROM debian:bookworm-slim AS runtime
RUN apt-get update \
 && apt-get install -y --no-install-recommends ca-certificates curl \
 && rm -rf /var/lib/apt/lists/* \
 && groupadd --system --gid 10001 collic \
 && useradd --system --uid 10001 --gid collic --home-dir /app --shell /usr/sbin/nologin collic
WORKDIR /app
COPY --from=builder /src/target/release/collic /usr/local/bin/collic
# The runner resolves models relative to the working directory (models/<id>.json).
COPY --from=builder /src/models ./models
RUN mkdir -p /app/data && chown collic:collic /app/data
USER collic:collic
# SQLite default when no COLLIC_DB is given (embedded mode, one container).
ENV COLLIC_DB=/app/data/collic.db \
    COLLIC_BIND=0.0.0.0:8080
EXPOSE 8080
# The API's health check; worker containers override it (see compose.yaml).
HEALTHCHECK --interval=10s --timeout=3s --start-period=20s --retries=3 \
  CMD curl -fsS http://127.0.0.1:8080/healthz || exit 1
# SIGTERM (docker stop) shuts down gracefully: running jobs go back to the queue.
STOPSIGNAL SIGTERM
ENTRYPOINT ["collic"]
CMD ["serve"]
