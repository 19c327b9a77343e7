"""Fixtures of the viewer's dashboard tests (import them into a test module to use them): a demo
database of their own (live episodes get recorded into it, so the shared ``demo`` of
``tests/viewer/conftest.py`` keeps its episode lists) and the real dashboard over it, without the
web UI (the browser tests serve their own, with it)."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from april.config import RunConfig
from april.metrics import EpisodeRecord
from benchmarks.viewer_demo import DemoDB, build_demo_db, serve_dashboard
from server.viewer.source import EpisodeInfo, RunInfo, sort_episodes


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


@contextlib.contextmanager
def no_atomic() -> Iterator[None]:
    """A stand-in for ``server.atomic()`` where grouping does not matter (a Playback's tests)."""
    yield


@dataclass
class MemorySource:
    """Runs, episodes and artifact paths held in memory: a viewer :class:`~server.viewer.source.Source`
    for tests that need no database."""

    _runs: dict[int, RunInfo] = field(default_factory=dict)
    _episodes: dict[int, tuple[EpisodeInfo, EpisodeRecord]] = field(default_factory=dict)
    _artifacts: dict[tuple[int, str], Path] = field(default_factory=dict)
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def add_run(self, cfg: RunConfig, *, name: str | None = None, status: str = "succeeded") -> int:
        with self._lock:
            run_id = len(self._runs) + 1
            self._runs[run_id] = RunInfo(run_id, name or cfg.name, status, cfg)
        return run_id

    def add_episode(self, run_id: int, record: EpisodeRecord) -> int:
        with self._lock:
            ep_id = len(self._episodes) + 1
            info = EpisodeInfo(ep_id, run_id, record.phase, record.index, record.length, record.success)
            self._episodes[ep_id] = (info, record)
        return ep_id

    def runs(self) -> list[RunInfo]:
        return sorted(self._runs.values(), key=lambda r: -r.id)

    def run(self, run_id: int) -> RunInfo | None:
        return self._runs.get(run_id)

    def episodes(self, run_id: int) -> list[EpisodeInfo]:
        return sort_episodes([i for i, _ in self._episodes.values() if i.run_id == run_id])

    def episode(self, episode_id: int) -> EpisodeRecord:
        if episode_id not in self._episodes:
            raise KeyError(f"viewer: no episode with id {episode_id}; pick one from the run's list")
        return self._episodes[episode_id][1]

    def record_episode(self, run_id: int, record: EpisodeRecord) -> int:
        return self.add_episode(run_id, record)

    def artifact(self, run_id: int, name: str) -> Path | None:
        p = self._artifacts.get((run_id, name))
        return p if p is not None and p.exists() else None
