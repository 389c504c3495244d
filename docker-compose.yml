# The production topology on one host: `docker compose up -d --scale worker=4`.
# api and worker share the data volume (uploads, results' files); PostgreSQL holds the rows; Valkey
# the queue, with append-only persistence and no eviction (a queued job must never be dropped).
x-vbi: &vbi
  build: .
  image: vbi-vision:latest
  environment:
    VBI_DATA_DIR: /data
    VBI_DATABASE_URL: postgresql+psycopg://vbi:vbi@postgres:5432/vbi
    VBI_BROKER_URL: redis://valkey:6379/0
    VBI_BOOTSTRAP_API_KEY: ${VBI_BOOTSTRAP_API_KEY:?set VBI_BOOTSTRAP_API_KEY (16+ characters)}
  volumes:
    - vbi-data:/data
  depends_on:
    postgres: {condition: service_healthy}
    valkey: {condition: service_healthy}
    migrate: {condition: service_completed_successfully}
  restart: unless-stopped

services:
  migrate:
    <<: *vbi
    command: ["vbi", "db", "upgrade"]
    depends_on:
      postgres: {condition: service_healthy}
    restart: "no"

  api:
    <<: *vbi
    command: ["vbi", "api", "--host", "0.0.0.0", "--port", "8000"]
    ports: ["8000:8000"]

  worker:
    <<: *vbi
    command: ["vbi", "worker", "--concurrency", "1"]
    stop_grace_period: 2m  # let a running analysis finish (acks_late redelivers it otherwise)

  sweeper:  # the periodic requeue of lost jobs: exactly one
    <<: *vbi
    command: ["python", "-m", "celery", "-A", "workers.celery_app", "beat", "--schedule", "/data/celerybeat-schedule"]

  valkey:
    image: valkey/valkey:8
    command: ["valkey-server", "--appendonly", "yes", "--appendfsync", "everysec", "--maxmemory-policy", "noeviction"]
    volumes: ["valkey-data:/data"]
    healthcheck:
      test: ["CMD", "valkey-cli", "ping"]
      interval: 5s
      retries: 10
    restart: unless-stopped

  postgres:
    image: postgres:16
    environment:
      POSTGRES_USER: vbi
      POSTGRES_PASSWORD: vbi
      POSTGRES_DB: vbi
    volumes: ["pg-data:/var/lib/postgresql/data"]
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U vbi -d vbi"]
      interval: 5s
      retries: 10
    restart: unless-stopped

volumes:
  vbi-data:
  valkey-data:
  pg-data:
