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
