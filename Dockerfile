# syntax=docker/dockerfile:1
#
# pursuit: the planning service (`pursuit serve`) and the vehicle bridge
# (`vehicle-bridge`) in one slim image.
#
#   docker build -t pursuit .
#   docker run --rm -p 8080:8080 -p 7447:7447 pursuit            # service, peer mode
#   docker run --rm --entrypoint vehicle-bridge pursuit --sim ... # simulated vehicle
#
# See compose.yaml for a Zenoh router + service + simulated vehicle.

ARG RUST_IMAGE=rust:1-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

# ---- builder ---------------------------------------------------------------------
FROM ${RUST_IMAGE} AS builder
WORKDIR /src
# Only what the build needs (see .dockerignore); the lock file pins every crate.
COPY Cargo.toml Cargo.lock ./
COPY src ./src
COPY benches ./benches
COPY clients ./clients
COPY api ./api
COPY scenarios ./scenarios
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    --mount=type=cache,target=/src/target \
    cargo build --release --locked -p pursuit -p vehicle-bridge \
    && mkdir -p /out \
    && cp target/release/pursuit target/release/vehicle-bridge /out/

# ---- runtime ---------------------------------------------------------------------
FROM ${RUNTIME_IMAGE} AS runtime
# curl: the compose healthcheck on /livez; ca-certificates: TLS to Zenoh routers.
RUN apt-get update \
    && apt-get install -y --no-install-recommends ca-certificates curl tini \
    && rm -rf /var/lib/apt/lists/* \
    && useradd --system --uid 10001 --home-dir /var/lib/pursuit --create-home pursuit
COPY --from=builder /out/pursuit /out/vehicle-bridge /usr/local/bin/
COPY --from=builder /src/scenarios /usr/share/pursuit/scenarios
COPY --from=builder /src/api /usr/share/pursuit/api
USER pursuit
WORKDIR /var/lib/pursuit
VOLUME ["/var/lib/pursuit"]
ENV RUST_LOG=info \
    PURSUIT_HTTP=0.0.0.0:8080 \
    PURSUIT_DB=/var/lib/pursuit/pursuit.redb
# 8080: HTTP API; 7447: Zenoh (when the service listens, e.g. --zenoh-listen tcp/0.0.0.0:7447).
EXPOSE 8080 7447
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=5 \
    CMD curl -fsS http://127.0.0.1:8080/livez || exit 1
ENTRYPOINT ["/usr/bin/tini", "--", "pursuit"]
CMD ["serve"]
