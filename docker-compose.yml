# A clinic deployment in two tiers: a Zenoh router, PostgreSQL, two API replicas (the
# dashboard and the API, storing nothing), two ingest workers (each the rigs of one shard:
# CRC-32 of the rig id modulo 2) and one simulated controller per rig. Growing each tier:
# docs/scaling.md. Secrets come from the environment (an .env file beside this one), never
# from here:
#   POSTGRES_PASSWORD=...  REHAB_SECRET_KEY=...  (48+ random characters each)
# Both replicas must have the same REHAB_SECRET_KEY (sign-ins, CSRF and capabilities are
# HMACs under it); everything else they share is in PostgreSQL and on the bus.
# The replicas are published on two ports (8001, 8002): the clinic's load balancer or
# reverse proxy fronts them (any HTTP one, no sticky sessions; health check GET /readyz).
# The bus is mutual TLS with access control (docs/deploy.md). Certificates come from the
# clinic CA, made and kept on an admin machine (never in a container), then bundled here:
#   rehab pki init ; rehab pki issue --server --router --host zenoh
#   rehab pki issue --rig rig-1 ; rehab pki issue --rig rig-4
#   for n in router server rig-1 rig-4; do rehab pki bundle $n --out deploy/pki/$n; done
# The API replicas and the ingest workers are the server identity (they mount its bundle);
# each service mounts only its own bundle, read-only; no bundle holds the CA key.
# rig-1 falls in shard 1/2 and rig-4 in shard 0/2, so each worker has a rig here.
# The image (Dockerfile) carries the dashboard and runs as the non-root user rehab (uid 10001);
# named volumes take that owner from it.
# Start: docker compose up -d ; create the first user:
#   docker compose run --rm api-1 rehab user create --username admin --role admin
name: rehab

# Shared pieces (YAML anchors; Compose ignores the x- keys themselves).
x-server-pki: &server-pki
  - ./deploy/pki/server:/pki:ro
x-after-migrate: &after-migrate
  migrate:
    condition: service_completed_successfully
  zenoh:
    condition: service_started
x-api-environment: &api-environment
  REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?}@postgres:5432/rehab
  REHAB_SECRET_KEY: ${REHAB_SECRET_KEY:?set REHAB_SECRET_KEY in .env}
  REHAB_COOKIE_SECURE: "true"
  REHAB_INGEST: "0"
  REHAB_ZENOH_MODE: client
  REHAB_ZENOH_CONNECT: '["tls/zenoh:7447"]'
  REHAB_PKI_DIR: /pki
  # the clinic's time zone (IANA name) for recommendations and reports
  REHAB_TIMEZONE: ${REHAB_TIMEZONE:-UTC}
x-api-healthcheck: &api-healthcheck
  test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
  interval: 10s
  timeout: 3s
  start_period: 60s
  retries: 5
# --no-ingest: starts, stops and configures sessions over the bus and serves the live views;
# the ingest workers store the telemetry (replicas storing it too would store every sample
# once per replica).
x-api-command: &api-command ["rehab", "server", "--host", "0.0.0.0", "--port", "8000", "--no-ingest"]
x-ingest-environment: &ingest-environment
  REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?}@postgres:5432/rehab
  REHAB_ZENOH_MODE: client
  REHAB_ZENOH_CONNECT: '["tls/zenoh:7447"]'
  REHAB_PKI_DIR: /pki
x-no-http: &no-http
  disable: true  # no HTTP here (a worker's figures: its log, every 60 s; a rig's: its status)
x-after-router: &after-router
  zenoh:
    condition: service_started

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    # router.json5 (rehab pki bundle router): TLS only, client certificates required, the
    # ACL generated from the enrolled rigs. More routers (one per site or region, linked to
    # each other): docs/scaling.md.
    command: ["-c", "/pki/router.json5", "--no-multicast-scouting"]
    volumes:
      - ./deploy/pki/router:/pki:ro
    ports:
      - "7447:7447"
    restart: unless-stopped

  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: rehab
      POSTGRES_DB: rehab
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:?set POSTGRES_PASSWORD in .env}
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U rehab -d rehab"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  migrate:
    image: rehab:0.1.0
    build: .
    command: ["rehab", "db", "upgrade"]
    healthcheck:
      disable: true  # a one-off job: the image's HEALTHCHECK is the server's /readyz
    environment:
      REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?}@postgres:5432/rehab
    depends_on:
      postgres:
        condition: service_healthy

  api-1:
    image: rehab:0.1.0
    build: .
    command: *api-command
    environment: *api-environment
    volumes: *server-pki
    ports:
      - "8001:8000"
    depends_on: *after-migrate
    healthcheck: *api-healthcheck
    restart: unless-stopped

  api-2:
    image: rehab:0.1.0
    build: .
    command: *api-command
    environment: *api-environment
    volumes: *server-pki
    ports:
      - "8002:8000"
    depends_on: *after-migrate
    healthcheck: *api-healthcheck
    restart: unless-stopped

  ingest-0:
    image: rehab:0.1.0
    build: .
    command: ["rehab", "ingest", "--shard", "0/2", "--stats", "60"]
    environment: *ingest-environment
    volumes: *server-pki
    depends_on: *after-migrate
    healthcheck: *no-http
    stop_grace_period: 30s  # SIGTERM: what is pending is stored before it exits
    restart: unless-stopped

  ingest-1:
    image: rehab:0.1.0
    build: .
    command: ["rehab", "ingest", "--shard", "1/2", "--stats", "60"]
    environment: *ingest-environment
    volumes: *server-pki
    depends_on: *after-migrate
    healthcheck: *no-http
    stop_grace_period: 30s
    restart: unless-stopped

  controller-rig-1:
    image: rehab:0.1.0
    build: .
    # --sim drives the simulated rig; a real rig's driver plugs into HardwareRig.
    command: ["rehab", "controller", "--rig", "rig-1", "--sim", "--mode", "client",
              "--connect", "tls/zenoh:7447", "--pki", "/pki",
              "--journal", "/var/lib/rehab/journal"]
    volumes:
      - journal-rig-1:/var/lib/rehab/journal
      - ./deploy/pki/rig-1:/pki:ro
    cap_add:
      - SYS_NICE
    healthcheck: *no-http
    depends_on: *after-router
    restart: unless-stopped

  controller-rig-4:
    image: rehab:0.1.0
    build: .
    command: ["rehab", "controller", "--rig", "rig-4", "--sim", "--mode", "client",
              "--connect", "tls/zenoh:7447", "--pki", "/pki",
              "--journal", "/var/lib/rehab/journal"]
    volumes:
      - journal-rig-4:/var/lib/rehab/journal
      - ./deploy/pki/rig-4:/pki:ro
    cap_add:
      - SYS_NICE
    healthcheck: *no-http
    depends_on: *after-router
    restart: unless-stopped

volumes:
  pgdata:
  journal-rig-1:
  journal-rig-4:
