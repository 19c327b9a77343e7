"""Fixtures for the dashboard's tests: the built web UI, a real server on a temporary database, Chromium.

The server is ``python -m server`` in a subprocess (:class:`tests.support.server.ServerProcess`) over a SQLite
file in a temporary folder, with the real job dispatcher and pipeline; the browser is Debian's
``/usr/bin/chromium`` through Playwright. Screenshots go to ``test-artifacts/web/``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from april.results import REPO_ROOT
from tests.support.server import TINY_BUDGET, TINY_EXPLORE

WEB = REPO_ROOT / "web"
ARTIFACTS = REPO_ROOT / "test-artifacts" / "web"

# The brief's tiny run: the whole pipeline (explore, GP, perception, A2C, evaluation) in seconds.
TINY: dict[str, Any] = {"budget": TINY_BUDGET, "explore": TINY_EXPLORE, "threads": 1}


def _newest_mtime(*roots: Path) -> float:
    return max((p.stat().st_mtime for r in roots for p in r.rglob("*") if p.is_file()), default=0.0)


def npm_ready() -> str | None:
    """Why the web tests cannot run here (no npm / no node_modules), or None."""
    if shutil.which("npm") is None:
        return "npm is not installed (Node 20+ is needed for the web UI)"
    if not (WEB / "node_modules" / ".package-lock.json").is_file():  # npm writes it last
        return "web/node_modules is missing or half installed: run `make web` (npm ci && npm run build)"
    return None


@pytest.fixture(scope="session")
def web_dist() -> Path:
    """web/dist, rebuilt when any source is newer than the build."""
    return ensure_web_dist()


def ensure_web_dist() -> Path:
    """web/dist, rebuilt (``npm run build``) when any source is newer than the build."""
    why = npm_ready()
    if why:
        pytest.fail(why)
    dist = WEB / "dist"
    index = dist / "index.html"
    sources = [WEB / "src", WEB / "index.html", WEB / "package.json"]
    newest = max(_newest_mtime(WEB / "src"), *(p.stat().st_mtime for p in sources[1:]))
    if not index.is_file() or index.stat().st_mtime < newest:
        subprocess.run(["npm", "run", "build"], cwd=WEB, check=True, capture_output=True, timeout=300)
    return dist


@pytest.fixture(scope="module")
def live(web_dist: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """A real server (dispatcher on, two workers: the compare test's runs go side by side) over a
    fresh SQLite file."""
    from tests.support.server import ServerProcess

    folder = tmp_path_factory.mktemp("web-server")
    with ServerProcess.in_folder(folder, concurrency=2, poll_s=0.1, web_dist=web_dist) as srv:
        yield srv


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    """Headless Debian Chromium (Playwright's sync API)."""
    from playwright.sync_api import sync_playwright

    from benchmarks.web import launch_chromium

    with sync_playwright() as p:
        b = launch_chromium(p)
        yield b
        b.close()


@pytest.fixture
def page(browser: Any, request: pytest.FixtureRequest) -> Iterator[Any]:
    """A fresh 1280×800 page that fails the test on any uncaught page error."""
    ctx = browser.new_context(viewport={"width": 1280, "height": 800}, accept_downloads=True)
    pg = ctx.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda e: errors.append(str(e)))
    pg.page_errors = errors  # a test may assert on them itself, before teardown does
    pg.set_default_timeout(20_000)
    yield pg
    ctx.close()
    assert not errors, f"uncaught errors in the page: {errors}"


def shot(page: Any, name: str) -> Path:
    """Save a full-page screenshot to test-artifacts/web/NAME.png."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def pytest_configure(config: pytest.Config) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
