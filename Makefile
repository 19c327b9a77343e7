# The README's two commands: `make run` (set up, build, start the dashboard) and `make test`.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: system setup lock web types run test test-fast lint bench clean screenshot loadgen bench-load

# the system packages (Mesa EGL, Chromium, docker-compose): installed as root, named otherwise
system:
	@bash scripts/setup-system.sh

# The Python side installs exactly uv.lock (every package, transitive ones too, pinned with hashes):
# uv is bootstrapped from scripts/uv-bootstrap.txt (exported from the lock, hashes checked), then
# `uv sync --frozen` installs the lock and the project, resolving nothing. `make lock` re-resolves.
export UV_PYTHON_DOWNLOADS := never
# uv writes no .pyc by default, and where PYTHONDONTWRITEBYTECODE is set (as on the project's machines)
# nothing ever does: every process then compiled torch from source, 4.5 s for `import torch` and
# 6 s more for torch._dynamo (the renderer's); with the bytecode written at install, 3.1 s and 2.7 s
# (docs/development.md). The Dockerfile sets the same.
export UV_COMPILE_BYTECODE := 1
export UV_PROJECT_ENVIRONMENT := $(VENV)
UV := $(BIN)/uv

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(UV): scripts/uv-bootstrap.txt | $(BIN)/python
	$(BIN)/python -m pip install -q --disable-pip-version-check --require-hashes --no-deps -r scripts/uv-bootstrap.txt
	touch $@

$(VENV)/.installed: uv.lock pyproject.toml | $(UV)
	$(UV) sync --frozen --all-extras --python $(BIN)/python
	touch $@

setup: $(VENV)/.installed

# the external load generator of `april bench load` (hey, Go; not part of `make test`): built from the
# Go module proxy into .tools/bin, version pinned (benchmarks/loadgen.py: HEY_MODULE)
HEY_MODULE := github.com/rakyll/hey@v0.1.5
loadgen: .tools/bin/hey
.tools/bin/hey:
	GOBIN=$(CURDIR)/.tools/bin GOFLAGS=-modcacherw go install $(HEY_MODULE)

# the load benchmark in one command (results/load.json / .md; ≈ 5 minutes): best on a quiet machine
bench-load: setup loadgen
	$(BIN)/april bench load

# re-resolve every package to the newest inside pyproject's ranges (docs/development.md: the upgrade routine)
lock: | $(UV)
	$(UV) lock --upgrade
	$(UV) export --frozen --only-group dev --no-emit-project --format requirements-txt -o scripts/uv-bootstrap.txt
	$(UV) sync --frozen --all-extras --python $(BIN)/python
	touch $(VENV)/.installed

web: setup
	@if [ -f web/package.json ]; then cd web && npm ci --no-audit --no-fund && npm run build; fi

# web/src/api_types.ts from the server's OpenAPI schema (openapi-typescript; committed, so a fresh
# clone builds the page without Python): run after changing server/models.py or a route
types: setup
	@[ -f web/node_modules/.package-lock.json ] || (cd web && npm ci --no-audit --no-fund)  # written last: an interrupted install is redone
	$(BIN)/python scripts/gen_types.py

run: system setup web
	$(BIN)/april serve

test: system setup web
	$(BIN)/ruff check april server benchmarks scripts tests
	$(BIN)/pytest -q

test-fast: setup
	$(BIN)/pytest -q -m "not slow and not browser"

lint: setup
	$(BIN)/ruff check april server benchmarks scripts tests
	$(BIN)/ruff format --check april server benchmarks scripts tests

# the README's pictures (docs/dashboard.png, and docs/compare.png with SHOT_GROUP) from a real database,
# served by a dashboard that runs no jobs (checked unchanged after); no other server may serve SHOT_DB meanwhile
SHOT_DB ?= experiments.db
SHOT_ARTIFACTS ?= artifacts
SHOT_GROUP ?=
screenshot: setup
	$(BIN)/python scripts/screenshot.py --db $(SHOT_DB) --artifacts $(SHOT_ARTIFACTS) $(if $(SHOT_GROUP),--compare $(SHOT_GROUP))

clean:
	rm -rf $(VENV) web/node_modules web/dist
