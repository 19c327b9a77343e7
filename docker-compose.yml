# The dashboard plus a Ray head and workers: `docker compose up --scale ray-worker=4`.
# The dashboard binds 0.0.0.0 inside its container, so every route but /api/health needs
# APRIL_TOKEN (set it in the environment or an .env file beside this file). The 3-D viewer
# (viser, no auth of its own) binds the container's loopback only; browsers reach it through the
# dashboard's port at /viewer/, behind the same token (docs/viewer.md). So 8000 is the one port.
#
# Only the dashboard mounts the data volume (the SQLite file and the run folders). Workers have no
# shared disk: each Ray task gets the dashboard's URL (APRIL_PUBLIC_URL, by service name) and a
# per-run token, reports over HTTP (/api/ingest) and uploads its files; a resumed run downloads its
# checkpoint first, so it may resume on any worker. GPU workers: uncomment `deploy.resources` below
# (needs the NVIDIA container toolkit) and set APRIL_RAY_GPUS_PER_RUN (e.g. 0.5: two runs per GPU).
#
# PostgreSQL instead of the SQLite file (issue 38): `docker compose --profile postgres up
# postgres dashboard-pg ray-head ray-worker` starts a PostgreSQL 15 server (its data in the
# `april-pg` volume, reachable only on the compose network) and a dashboard on it at
# 127.0.0.1:8001, the same image and settings but APRIL_DATABASE_URL=postgresql+psycopg://….
# The Ray workers are the same workers: they never open the database (each job carries its
# dashboard's URL, APRIL_PUBLIC_URL), so one pool serves either dashboard. Set APRIL_PG_PASSWORD.
services:
  dashboard:
    build: .
    image: april-lab:latest
    command: ["april", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      APRIL_DATABASE_URL: sqlite:////data/experiments.db
      APRIL_ARTIFACTS_DIR: /data/artifacts
      APRIL_EXECUTOR: ray
      APRIL_RAY_ADDRESS: ray-head:6379
      APRIL_PUBLIC_URL: http://dashboard:8000
      APRIL_CONCURRENCY: ${APRIL_CONCURRENCY:-4}
      APRIL_RAY_GPUS_PER_RUN: ${APRIL_RAY_GPUS_PER_RUN:-0}
      APRIL_TOKEN: ${APRIL_TOKEN:?set APRIL_TOKEN to protect the dashboard}
    ports:
      - "127.0.0.1:8000:8000"
    volumes:
      - april-data:/data
    depends_on:
      - ray-head

  postgres:
    profiles: ["postgres"]
    image: postgres:15
    environment:
      POSTGRES_USER: april
      POSTGRES_DB: april
      POSTGRES_PASSWORD: ${APRIL_PG_PASSWORD:-april-change-me}
    volumes:
      - april-pg:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U april -d april"]
      interval: 5s
      timeout: 5s
      retries: 12

  dashboard-pg:
    profiles: ["postgres"]
    image: april-lab:latest
    command: ["april", "serve", "--host", "0.0.0.0", "--port", "8000"]
    environment:
      APRIL_DATABASE_URL: postgresql+psycopg://april:${APRIL_PG_PASSWORD:-april-change-me}@postgres:5432/april
      APRIL_ARTIFACTS_DIR: /data/artifacts
      APRIL_EXECUTOR: ray
      APRIL_RAY_ADDRESS: ray-head:6379
      APRIL_PUBLIC_URL: http://dashboard-pg:8000
      APRIL_CONCURRENCY: ${APRIL_CONCURRENCY:-4}
      APRIL_RAY_GPUS_PER_RUN: ${APRIL_RAY_GPUS_PER_RUN:-0}
      APRIL_TOKEN: ${APRIL_TOKEN:?set APRIL_TOKEN to protect the dashboard}
    ports:
      - "127.0.0.1:8001:8000"
    volumes:
      - april-pg-artifacts:/data
    depends_on:
      postgres:
        condition: service_healthy
      ray-head:
        condition: service_started

  ray-head:
    image: april-lab:latest
    command: ["ray", "start", "--head", "--port=6379", "--dashboard-host=0.0.0.0", "--num-cpus=0", "--block"]
    shm_size: 2gb

  ray-worker:
    image: april-lab:latest
    command: ["ray", "start", "--address=ray-head:6379", "--block"]
    shm_size: 2gb
    environment:
      MUJOCO_GL: egl
      APRIL_WORKER_DIR: /tmp/april-worker  # scratch run folders, mirrored to the dashboard
    depends_on:
      - ray-head
    deploy:
      replicas: 2
      # resources:
      #   reservations:
      #     devices:
      #       - driver: nvidia
      #         count: 1
      #         capabilities: [gpu]

volumes:
  april-data:
  april-pg:
  april-pg-artifacts:
