"""Fixtures of the viewer's dashboard tests (import them into a test module to use them): a demo
database of their own (live episodes get recorded into it, so the shared ``demo`` of
``tests/viewer/conftest.py`` keeps its episode lists) and the real dashboard over it, without the
web UI (the browser tests serve their own, with it)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import Any

import pytest

from benchmarks.viewer_demo import DemoDB, build_demo_db, serve_dashboard


@pytest.fixture(scope="session")
def live_demo(tmp_path_factory) -> DemoDB:
    """Two runs (gt and perceived input) with episodes, decoder, GP and a policy (benchmarks.viewer_demo)."""
    return build_demo_db(tmp_path_factory.mktemp("viewer-live-db"), episodes=2, max_steps=12)


@pytest.fixture(scope="session")
def api_dashboard(live_demo: DemoDB) -> Iterator[Any]:
    """The dashboard (API and viewer, no web UI, no dispatcher) over ``live_demo``, served by uvicorn."""
    with serve_dashboard(live_demo) as app:
        yield app


def session_for_tab(app: Any, tab: str, timeout: float = 60.0) -> Any:
    """The viewer session of the tab named ``tab`` once its first selection is done."""
    viewer = app.state.viewer.app
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = viewer._tabs.get(tab)
        if s is not None and getattr(s, "ready", False):
            return s
        time.sleep(0.05)
    raise AssertionError(f"no viewer session for tab {tab!r} after {timeout:.0f}s")
