# syntax=docker/dockerfile:1
#
# pursuit: the planning service (`pursuit serve`) and the vehicle bridge
# (`vehicle-bridge`) in one slim image.
#
#   docker build -t pursuit .                  # or: podman build --format docker ...
#   docker run --rm -p 127.0.0.1:8080:8080 pursuit                    # service, peer mode
#   docker run --rm --entrypoint vehicle-bridge pursuit --sim ...      # simulated vehicle
#
# See compose.yaml for a Zenoh router + service + simulated vehicle, and
# scripts/compose-test, which builds this file with base images made locally
# (RUST_IMAGE, RUNTIME_IMAGE) and tests the compose deployment.

ARG RUST_IMAGE=rust:1-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

# ---- builder ---------------------------------------------------------------------
FROM ${RUST_IMAGE} AS builder
WORKDIR /src
# 1. The dependencies alone, in their own layer: manifests, the lock file (--locked: it
#    pins every crate) and stub sources. A source change leaves this layer cached.
#    The benches are not built here but the manifest declares them: a stub per
#    `[[bench]]` name, so editing a bench leaves this layer cached too.
COPY Cargo.toml Cargo.lock ./
COPY clients/vehicle-bridge/Cargo.toml ./clients/vehicle-bridge/
RUN mkdir -p src benches clients/vehicle-bridge/src clients/vehicle-bridge/benches \
    && for b in $(awk '/^\[\[bench\]\]/ { b = 1; next } b && $1 == "name" { gsub(/"/, "", $3); print $3; b = 0 }' Cargo.toml); do \
        echo 'fn main() {}' >"benches/$b.rs"; done \
    && echo 'fn main() {}' >src/main.rs && touch src/lib.rs \
    && echo 'fn main() {}' >clients/vehicle-bridge/src/main.rs \
    && touch clients/vehicle-bridge/src/lib.rs \
    && echo 'fn main() {}' >clients/vehicle-bridge/benches/detect.rs
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    cargo build --release --locked -p pursuit -p vehicle-bridge
# 2. The sources (see .dockerignore). `touch`: newer than the stubs' build.
COPY src ./src
COPY clients ./clients
COPY api ./api
COPY scenarios ./scenarios
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    find src clients -name '*.rs' -exec touch {} + \
    && cargo build --release --locked -p pursuit -p vehicle-bridge \
    && mkdir -p /out \
    && cp target/release/pursuit target/release/vehicle-bridge /out/
# No symbol tables in the image (backtraces keep function names from .eh_frame-less
# addresses only; build locally for debugging).
RUN strip /out/pursuit /out/vehicle-bridge

# ---- runtime ---------------------------------------------------------------------
# The binaries need only libc and libgcc_s (TLS is rustls with built-in roots); tini
# is PID 1. The healthcheck is `pursuit healthcheck` (no curl).
FROM ${RUNTIME_IMAGE} AS runtime
RUN apt-get update \
    && apt-get install -y --no-install-recommends tini \
    && rm -rf /var/lib/apt/lists/* /var/cache/apt/*.bin /var/log/apt /var/log/dpkg.log \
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
    CMD ["pursuit", "healthcheck"]
ENTRYPOINT ["/usr/bin/tini", "--", "pursuit"]
CMD ["serve"]
