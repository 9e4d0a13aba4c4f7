# The Zenoh router (zenohd) built from its crate, standing in for eclipse/zenoh where
# that image cannot be pulled. scripts/compose-test passes the version of the zenoh
# crate locked in Cargo.lock, and base images made on the machine:
#
#   podman build --build-arg ZENOH_VERSION=1.10.2 --build-arg RUST_IMAGE=... \
#       --build-arg RUNTIME_IMAGE=... -f scripts/zenohd.Containerfile -t zenohd scripts
ARG RUST_IMAGE=rust:1-slim-bookworm
ARG RUNTIME_IMAGE=debian:bookworm-slim

FROM ${RUST_IMAGE} AS builder
ARG ZENOH_VERSION
# --locked: zenohd's own lock file, whose zenoh is exactly ZENOH_VERSION.
RUN --mount=type=cache,target=/usr/local/cargo/registry \
    test -n "${ZENOH_VERSION}" \
    && cargo install --locked --root /out zenohd --version "=${ZENOH_VERSION}"
RUN strip /out/bin/zenohd

FROM ${RUNTIME_IMAGE}
COPY --from=builder /out/bin/zenohd /usr/local/bin/zenohd
RUN useradd --system --uid 10002 --home-dir /var/lib/zenohd --create-home zenohd
USER zenohd
WORKDIR /var/lib/zenohd
EXPOSE 7447
ENTRYPOINT ["/usr/local/bin/zenohd"]
