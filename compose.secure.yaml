# Zenoh over TLS with user/password authentication, an access-control list and signed
# plans, on top of compose.yaml:
#
#   scripts/gen-zenoh-certs "$PWD/zenoh-secrets"        # once: CA, router cert, users,
#                                                       # ACL, plan keys
#   export PURSUIT_ZENOH_SECRETS="$PWD/zenoh-secrets"   # absolute path (podman-compose)
#   docker compose -f compose.yaml -f compose.secure.yaml up -d
#
# The router listens on tls/0.0.0.0:7447 only, admits the users of users.txt and
# enforces the access-control list of zenohd.json5 (api/zenoh.md, "Security"): only
# the service puts plans and estimates, only vehicle pursuer-1 its own observations,
# mission and liveliness token. The service and the vehicle connect with their own
# --zenoh-config (endpoint, CA, credentials); the service signs every plan with the
# vehicle's key derived from plan-signing.key, the vehicle obeys only plans that verify
# under vehicle.plan-key. All are mounted as secrets under /run/secrets. For more
# vehicles: gen-zenoh-certs DIR --vehicle ID ... (one user, config and plan key each).
# The files are bind mounts:
# they must be readable by the containers' users (gen-zenoh-certs makes them 0644 in
# a 0700 directory).
services:
  router:
    command: ["-c", "/run/secrets/zenohd.json5"]
    secrets:
      # Zenoh reads a config file by its extension, hence the targets.
      - source: zenohd-config
        target: zenohd.json5
      - zenoh-router-cert
      - zenoh-router-key
      - zenoh-users

  service:
    environment:
      PURSUIT_ZENOH_CONNECT: tls/router:7447
      PURSUIT_ZENOH_CONFIG: /run/secrets/zenoh-service.json5
      PURSUIT_PLAN_SIGNING_KEY: /run/secrets/zenoh-plan-signing-key
    secrets:
      - source: zenoh-service-config
        target: zenoh-service.json5
      - zenoh-ca
      - zenoh-plan-signing-key

  vehicle:
    environment:
      PURSUIT_ZENOH_CONNECT: tls/router:7447
      PURSUIT_ZENOH_CONFIG: /run/secrets/zenoh-vehicle.json5
      PURSUIT_PLAN_KEY: /run/secrets/zenoh-vehicle-plan-key
    secrets:
      - source: zenoh-vehicle-config
        target: zenoh-vehicle.json5
      - zenoh-ca
      - zenoh-vehicle-plan-key

secrets:
  zenohd-config:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/zenohd.json5
  zenoh-router-cert:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/router.pem
  zenoh-router-key:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/router-key.pem
  zenoh-users:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/users.txt
  zenoh-ca:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/ca.pem
  zenoh-service-config:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/service-zenoh.json5
  zenoh-vehicle-config:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/vehicle-zenoh.json5
  zenoh-plan-signing-key:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/plan-signing.key
  zenoh-vehicle-plan-key:
    file: ${PURSUIT_ZENOH_SECRETS:-./zenoh-secrets}/vehicle.plan-key
