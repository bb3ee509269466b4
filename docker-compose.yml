# A clinic deployment: a Zenoh router, PostgreSQL, the session server and one controller per
# rig. Secrets come from the environment (an .env file beside this one), never from here:
#   POSTGRES_PASSWORD=...  REHAB_SECRET_KEY=...  (48+ random characters each)
# The bus is mutual TLS with access control (docs/deploy.md). Certificates come from the
# clinic CA, made and kept on an admin machine (never in a container), then bundled here:
#   rehab pki init ; rehab pki issue --server --router --host zenoh ; rehab pki issue --rig rig-1
#   for n in router server rig-1; do rehab pki bundle $n --out deploy/pki/$n; done
# Each service mounts only its own bundle, read-only; no bundle holds the CA key.
# The image (Dockerfile) carries the dashboard and runs as the non-root user rehab (uid 10001);
# named volumes take that owner from it.
# Start: docker compose up -d ; create the first user:
#   docker compose run --rm server rehab user create --username admin --role admin
name: rehab

services:
  zenoh:
    image: eclipse/zenoh:1.10.2
    # router.json5 (rehab pki bundle router): TLS only, client certificates required, the
    # ACL generated from the enrolled rigs.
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

  server:
    image: rehab:0.1.0
    build: .
    command: ["rehab", "server", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      REHAB_DATABASE_URL: postgresql+psycopg://rehab:${POSTGRES_PASSWORD:?}@postgres:5432/rehab
      REHAB_SECRET_KEY: ${REHAB_SECRET_KEY:?set REHAB_SECRET_KEY in .env}
      REHAB_COOKIE_SECURE: "true"
      REHAB_ZENOH_MODE: client
      REHAB_ZENOH_CONNECT: '["tls/zenoh:7447"]'
      REHAB_PKI_DIR: /pki
      # the clinic's time zone (IANA name) for recommendations and reports
      REHAB_TIMEZONE: ${REHAB_TIMEZONE:-UTC}
    volumes:
      - ./deploy/pki/server:/pki:ro
    ports:
      - "8000:8000"
    depends_on:
      migrate:
        condition: service_completed_successfully
      zenoh:
        condition: service_started
    healthcheck:
      test: ["CMD", "python", "-c", "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2)"]
      interval: 10s
      timeout: 3s
      start_period: 60s
      retries: 5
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
    healthcheck:
      disable: true  # no HTTP here: the rig's health is its status on the bus
    depends_on:
      zenoh:
        condition: service_started
    restart: unless-stopped

volumes:
  pgdata:
  journal-rig-1:
