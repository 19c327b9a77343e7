# One image for the dashboard and for Ray head/workers: the same `april` core everywhere.
# The Python side installs exactly uv.lock (as `make setup` does): uv from the lock's own hashes,
# then `uv sync --frozen`, which resolves nothing.
FROM python:3.11-slim-bookworm

ENV DEBIAN_FRONTEND=noninteractive MUJOCO_GL=egl PYOPENGL_PLATFORM=egl PIP_NO_CACHE_DIR=1 \
    UV_PYTHON_DOWNLOADS=never UV_PROJECT_ENVIRONMENT=/app/.venv UV_COMPILE_BYTECODE=1 \
    PATH=/app/.venv/bin:$PATH
RUN apt-get update \
 && apt-get install -y --no-install-recommends libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 nodejs npm make \
 && rm -rf /var/lib/apt/lists/*

WORKDIR /app
COPY scripts/uv-bootstrap.txt ./scripts/
RUN pip install --require-hashes --no-deps -r scripts/uv-bootstrap.txt
COPY pyproject.toml uv.lock README.md ./
# the locked dependencies first (a layer that survives code edits), then the project
RUN uv sync --frozen --no-install-project --extra ray --extra postgres --no-dev
COPY april ./april
COPY server ./server
COPY benchmarks ./benchmarks
RUN uv sync --frozen --extra ray --extra postgres --no-dev   # editable: the server finds web/dist beside it
COPY web ./web
RUN if [ -f web/package.json ]; then cd web && npm ci --no-audit --no-fund && npm run build; fi

EXPOSE 8000 8080
CMD ["april", "serve", "--host", "0.0.0.0"]
