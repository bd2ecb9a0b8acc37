# Production topology of the ccong service: PostgreSQL, Redis, the API and scalable Celery workers.
#   docker compose up -d --scale worker=4
# The API runs `alembic upgrade head` before it starts; it refuses an unmigrated database otherwise.

x-ccong-env: &ccong-env
  CCONG_DATABASE_URL: postgresql+psycopg://ccong:${POSTGRES_PASSWORD:-ccong}@postgres:5432/ccong
  CCONG_BROKER_URL: redis://redis:6379/0
  CCONG_REQUIRE_KEYS: ${CCONG_REQUIRE_KEYS:-true}
  CCONG_HEARTBEAT_STALE_S: "15"
  CCONG_MAX_ATTEMPTS: "3"
  CCONG_VISIBILITY_TIMEOUT_S: "21600"
  CCONG_JOB_SOFT_TIME_LIMIT_S: "14400"

services:
  postgres:
    image: postgres:15
    # each API process keeps up to CCONG_DB_POOL_SIZE (40) + 10 connections, each worker 2: the default 100
    # would be one busy API pair's whole allowance
    command: ["postgres", "-c", "max_connections=200"]
    environment:
      POSTGRES_USER: ccong
      POSTGRES_PASSWORD: ${POSTGRES_PASSWORD:-ccong}
      POSTGRES_DB: ccong
    volumes:
      - pgdata:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U ccong -d ccong"]
      interval: 5s
      timeout: 5s
      retries: 20
    restart: unless-stopped

  redis:
    image: redis:7
    command: ["redis-server", "--appendonly", "yes"]
    volumes:
      - redisdata:/data
    healthcheck:
      test: ["CMD", "redis-cli", "ping"]
      interval: 5s
      timeout: 3s
      retries: 20
    restart: unless-stopped

  api:
    build: .
    image: ccong:latest
    environment: *ccong-env
    # two API processes: with the solvers saturating the CPUs, reads had a p99 of 145-223 ms (median 185)
    # with two and 237 ms with one (bench/bench_load.py on 2 cores, docs/service.md)
    command: ["sh", "-c", "alembic upgrade head && exec ccong serve --host 0.0.0.0 --port 8000 --workers ${CCONG_API_WORKERS:-2}"]
    ports:
      - "${CCONG_PORT:-8000}:8000"
    depends_on:
      postgres:
        condition: service_healthy
      redis:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "curl", "-fsS", "http://127.0.0.1:8000/healthz"]
      interval: 10s
      timeout: 5s
      retries: 12
      start_period: 30s
    restart: unless-stopped

  worker:
    image: ccong:latest
    environment: *ccong-env
    command: ["celery", "-A", "worker.celery_app", "worker", "--concurrency", "1", "-Q", "ccong", "-l", "info",
              "--without-gossip", "--without-mingle"]
    depends_on:
      api:
        condition: service_healthy
    healthcheck:
      test: ["CMD-SHELL", "celery -A worker.celery_app inspect ping -d celery@$$HOSTNAME --timeout 10"]
      interval: 30s
      timeout: 20s
      retries: 3
      start_period: 30s
    # the solvers' nice +10 does not reach across containers (each is a cgroup the scheduler shares the CPU
    # between first): a quarter of the API's CPU weight keeps reads fast while the workers saturate the CPUs
    cpu_shares: 256
    # a warm shutdown lets the running MPC window finish (a window is seconds to a few minutes; IPOPT is
    # capped at max_cpu_s = 180 s per window); a job cut off anyway is redelivered (acks_late)
    stop_grace_period: 5m
    stop_signal: SIGTERM
    restart: unless-stopped

volumes:
  pgdata:
  redisdata:
