# A Zenoh router, the planning service as a Zenoh client of it, and a simulated
# vehicle (vehicle-bridge --sim) that publishes its mission, observations and liveliness
# token through the router and tracks the plans it receives.
#
#   docker compose up -d --build             # or: podman-compose up -d
#   curl http://127.0.0.1:8080/v1/vehicles/pursuer-1     # mode, link, estimate, plan
#
# Any start order works: the service and the vehicle retry the router until it
# answers. Ports are published on 127.0.0.1 only; set PURSUIT_HTTP_PUBLISH /
# PURSUIT_ZENOH_PUBLISH (e.g. 0.0.0.0:7447) to reach them from other machines.
# Zenoh over TLS with user/password authentication: add compose.secure.yaml.
# ZENOH_IMAGE: the router release matching the zenoh crate (1.10.2, see Cargo.lock);
# scripts/compose-test builds one from the zenohd crate when it cannot be pulled.
# The Zenoh settings are environment variables (PURSUIT_ZENOH_*, the same as the
# --zenoh-* flags) so that an override file can change them.
name: pursuit

services:
  router:
    image: ${ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    init: true
    restart: unless-stopped
    environment:
      RUST_LOG: info
    ports:
      - "${PURSUIT_ZENOH_PUBLISH:-127.0.0.1:7447}:7447/tcp"

  service:
    build:
      context: .
      dockerfile: Dockerfile
    image: ${PURSUIT_IMAGE:-pursuit:local}
    restart: unless-stopped
    depends_on:
      - router
    command:
      - serve
      - --http
      - 0.0.0.0:8080
      - --db
      - /var/lib/pursuit/pursuit.redb
    environment:
      RUST_LOG: info
      PURSUIT_ZENOH_MODE: client
      PURSUIT_ZENOH_CONNECT: tcp/router:7447
      PURSUIT_NO_MULTICAST_SCOUTING: "true"
    ports:
      - "${PURSUIT_HTTP_PUBLISH:-127.0.0.1:8080}:8080"
    volumes:
      - pursuit-db:/var/lib/pursuit
    healthcheck:
      test: ["CMD", "pursuit", "healthcheck"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 10s

  vehicle:
    image: ${PURSUIT_IMAGE:-pursuit:local}
    restart: on-failure
    depends_on:
      service:
        condition: service_healthy
    entrypoint: ["/usr/bin/tini", "--", "vehicle-bridge"]
    # The image's HTTP healthcheck is the service's; the bridge has no HTTP.
    healthcheck:
      test: ["NONE"]
    command:
      - --id
      - pursuer-1
      - --sim
      - --seed
      - "3"
      - --mission
      - /usr/share/pursuit/scenarios/compose-mission.json
    environment:
      RUST_LOG: info
      PURSUIT_ZENOH_MODE: client
      PURSUIT_ZENOH_CONNECT: tcp/router:7447
      PURSUIT_NO_MULTICAST_SCOUTING: "true"

volumes:
  pursuit-db: {}
