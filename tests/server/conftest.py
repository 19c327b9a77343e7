"""Fixtures: a real uvicorn server on a free loopback port, over a real SQLite file in tmp_path
(the helpers behind them are in :mod:`tests.support.server`), and a real PostgreSQL server for the
session (:mod:`tests.support.postgres`) with a fresh database per test that asks for one."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from benchmarks.postgres import PostgresServer, PostgresUnavailable
from server.settings import Settings
from tests.support.server import Live, ThreadServer, free_port

BACKENDS = ("sqlite", "postgres")


@pytest.fixture(scope="session")
def pg_server() -> Iterator[PostgresServer]:
    """One PostgreSQL server for the test session. Where it cannot start, every test that needs it
    fails with the reason (never a silent skip)."""
    try:
        server = PostgresServer().start()
    except PostgresUnavailable as e:
        pytest.fail(f"PostgreSQL could not be started for the Postgres tests: {e}", pytrace=False)
    yield server
    server.stop()


@pytest.fixture
def pg_url(pg_server: PostgresServer) -> Iterator[str]:
    """A fresh, empty database on the session's PostgreSQL server, dropped after the test."""
    url = pg_server.create_database()
    yield url
    pg_server.drop_database(url)


@pytest.fixture(params=BACKENDS)
def db_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """The store's database on each backend in turn: a SQLite file in tmp_path, then a fresh
    PostgreSQL database."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'experiments.db'}"
    return str(request.getfixturevalue("pg_url"))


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
