# One image for the dashboard and for Ray head/workers: the same `april` core everywhere.
FROM python:3.11-slim-bookworm

ENV DEBIAN_FRONTEND=noninteractive MUJOCO_GL=egl PYOPENGL_PLATFORM=egl PIP_NO_CACHE_DIR=1
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 nodejs npm make \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY pyproject.toml README.md ./
COPY april ./april
COPY server ./server
RUN pip install ".[ray,postgres]"
COPY web ./web
RUN if [ -f web/package.json ]; then cd web && npm ci --no-audit --no-fund && npm run build; fi

EXPOSE 8000 8080
CMD ["april", "serve", "--host", "0.0.0.0"]
