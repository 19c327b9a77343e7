"""Fixtures: a real uvicorn server on a free loopback port, over a real SQLite file in tmp_path
(the helpers behind them are in :mod:`tests.support.server`)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from server.settings import Settings
from tests.support.server import Live, ThreadServer, free_port


@pytest.fixture
def make_settings(tmp_path: Path) -> Callable[..., Settings]:
    """Settings over tmp_path (viewer off, quick dispatcher poll); keyword overrides."""

    def make(**overrides: Any) -> Settings:
        base: dict[str, Any] = {
            "database_url": f"sqlite:///{tmp_path / 'experiments.db'}",
            "artifacts_dir": tmp_path / "artifacts",
            "port": free_port(),
            "viewer": False,
            "poll_s": 0.1,
            "cancel_grace_s": 2.0,
            "web_dist": tmp_path / "no-web",
        }
        return Settings(**{**base, **overrides})

    return make


@pytest.fixture
def live(make_settings: Callable[..., Settings]) -> Iterator[Live]:
    """A server with the dispatcher off (API-only tests)."""
    with ThreadServer(make_settings(dispatcher=False)) as lv:
        yield lv


@pytest.fixture
def live_jobs(make_settings: Callable[..., Settings]) -> Iterator[Live]:
    """A server with the dispatcher and the local executor."""
    with ThreadServer(make_settings()) as lv:
        yield lv
