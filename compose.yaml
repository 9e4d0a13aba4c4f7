# A Zenoh router, the planning service as a Zenoh client of it, and a simulated
# vehicle (vehicle-bridge --sim) that publishes its mission, observations and liveliness
# token through the router and tracks the plans it receives.
#
#   docker compose up --build
#   curl http://localhost:8080/v1/vehicles/pursuer-1        # mode, link, estimate, plan
#
# Pin ZENOH_IMAGE to the router release matching the zenoh crate (1.10.x) in production.
name: pursuit

services:
  router:
    image: ${ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    init: true
    restart: unless-stopped
    environment:
      RUST_LOG: info
    ports:
      - "7447:7447/tcp"

  service:
    build:
      context: .
      dockerfile: Dockerfile
    image: pursuit:local
    restart: unless-stopped
    depends_on:
      - router
    command:
      - serve
      - --http
      - 0.0.0.0:8080
      - --db
      - /var/lib/pursuit/pursuit.redb
      - --zenoh-mode
      - client
      - --zenoh-connect
      - tcp/router:7447
      - --no-multicast-scouting
    environment:
      RUST_LOG: info
    ports:
      - "8080:8080"
    volumes:
      - pursuit-db:/var/lib/pursuit
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/livez"]
      interval: 10s
      timeout: 3s
      retries: 5
      start_period: 10s

  vehicle:
    image: pursuit:local
    restart: on-failure
    depends_on:
      service:
        condition: service_healthy
    entrypoint: ["/usr/bin/tini", "--", "vehicle-bridge"]
    # The image's HTTP healthcheck is the service's; the bridge has no HTTP.
    healthcheck:
      disable: true
    command:
      - --id
      - pursuer-1
      - --sim
      - --seed
      - "3"
      - --zenoh-mode
      - client
      - --zenoh-connect
      - tcp/router:7447
      - --no-multicast-scouting
      - --mission
      - /usr/share/pursuit/scenarios/compose-mission.json
    environment:
      RUST_LOG: info

volumes:
  pursuit-db: {}
