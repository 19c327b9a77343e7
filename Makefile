# The README's two commands: `make run` (set up, build, start the dashboard) and `make test`.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
export PYOPENGL_PLATFORM ?= egl

.PHONY: system setup web run test test-fast lint bench clean

# the system packages (Mesa EGL, Chromium, docker-compose): installed as root, named otherwise
system:
	@bash scripts/setup-system.sh

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/pip install -e ".[test,ray]"
	touch $@

setup: $(VENV)/.installed

web: setup
	@if [ -f web/package.json ]; then cd web && npm ci --no-audit --no-fund && npm run build; fi

run: system setup web
	$(BIN)/april serve

test: system setup web
	$(BIN)/ruff check april server tests
	$(BIN)/pytest -q

test-fast: setup
	$(BIN)/pytest -q -m "not slow and not browser"

lint: setup
	$(BIN)/ruff check april server tests
	$(BIN)/ruff format --check april server tests

clean:
	rm -rf $(VENV) web/node_modules web/dist
