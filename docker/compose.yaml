# collic scale-out: PostgreSQL, one API (no workers) and N stateless workers.
#   docker compose -f docker/compose.yaml up -d --build
#   docker compose -f docker/compose.yaml up -d --scale worker=8
# The API listens on http://localhost:8080 (see README "Docker and scaling workers").
name: collic

x-collic-env: &collic-env
  COLLIC_DB: postgres://collic:collic@postgres:5432/collic
  COLLIC_LEASE_SECS: "30"
  COLLIC_DB_MAX_CONNECTIONS: "4"

services:
  postgres:
    image: postgres:15
    environment:
      POSTGRES_USER: collic
      POSTGRES_PASSWORD: collic
      POSTGRES_DB: collic
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U collic -d collic"]
      interval: 5s
      timeout: 3s
      retries: 10
    restart: unless-stopped

  api:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: collic:latest
    command: ["serve", "--workers", "0", "--bind", "0.0.0.0:8080"]
    environment:
      <<: *collic-env
    ports:
      - "8080:8080"
    depends_on:
      postgres:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8080/healthz"]
      interval: 10s
      timeout: 3s
      start_period: 20s
      retries: 3
    stop_grace_period: 15s
    restart: unless-stopped

  worker:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: collic:latest
    command: ["worker", "--workers", "1"]
    environment:
      <<: *collic-env
    depends_on:
      postgres:
        condition: service_healthy
      api:
        condition: service_healthy
    # A worker has no HTTP port: healthy while its process runs (PID 1).
    healthcheck:
      test: ["CMD-SHELL", "kill -0 1"]
      interval: 10s
      timeout: 3s
      retries: 3
    deploy:
      replicas: 2
    # SIGTERM gives the running job back; a fit gets 10 s to stop.
    stop_grace_period: 15s
    restart: unless-stopped

volumes:
  pgdata:
