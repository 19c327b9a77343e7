"""Fixtures: a real uvicorn server on a free loopback port, over a real SQLite file in tmp_path."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn

from server.main import AprilServer, create_app
from server.settings import REPO_ROOT, Settings

TINY = {
    "budget": {"iterations": 2, "imagined_per_iter": 16, "updates_per_iter": 2, "eval_episodes": 3},
    "explore": {"episodes": 2, "perception_episodes": 1},
    "gp": {"train_iters": 5},
    "threads": 1,
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Live:
    """A running server: its base URL, settings and an HTTP client."""

    url: str
    settings: Settings
    client: httpx.Client

    def wait_status(self, run_id: int, statuses: set[str], timeout: float = 120.0) -> dict[str, Any]:
        """Poll a run until its status is one of ``statuses``; fail with its state otherwise."""
        deadline = time.monotonic() + timeout
        run: dict[str, Any] = {}
        while time.monotonic() < deadline:
            run = self.client.get(f"/api/runs/{run_id}").json()
            if run["status"] in statuses:
                return run
            time.sleep(0.2)
        raise AssertionError(f"run {run_id} never reached {statuses}: {json.dumps(run)[:2000]}")


class ThreadServer:
    """uvicorn in a background thread of the test process (lifespan and dispatcher included)."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        config = uvicorn.Config(
            create_app(settings), host="127.0.0.1", port=settings.port, log_level="warning"
        )
        self.server = AprilServer(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> Live:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("test server did not start")
            time.sleep(0.02)
        url = f"http://127.0.0.1:{self.settings.port}"
        headers = {"Authorization": f"Bearer {self.settings.token}"} if self.settings.token else {}
        self.client = httpx.Client(base_url=url, timeout=30, headers=headers)
        return Live(url, self.settings, self.client)

    def __exit__(self, *exc: object) -> None:
        self.client.close()
        self.server.should_exit = True
        self.thread.join(timeout=60)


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


class ProcessServer:
    """``python -m server`` as a child process (so a test can SIGKILL it)."""

    def __init__(self, settings: Settings, log_path: Path, argv: list[str] | None = None) -> None:
        self.settings, self.log_path = settings, log_path
        self.argv = argv or [sys.executable, "-m", "server"]
        self.proc: subprocess.Popen[bytes] | None = None

    def env(self) -> dict[str, str]:
        env = {**os.environ, "APRIL_DATABASE_URL": self.settings.database_url,
               "APRIL_ARTIFACTS_DIR": str(self.settings.artifacts_dir), "APRIL_PORT": str(self.settings.port),
               "APRIL_VIEWER": "false", "APRIL_POLL_S": "0.1", "APRIL_WEB_DIST": str(self.settings.web_dist)}  # fmt: skip
        if self.settings.token:
            env["APRIL_TOKEN"] = self.settings.token
        return env

    def spawn(self) -> subprocess.Popen[bytes]:
        """Start the process (not waiting for it to answer)."""
        log = open(self.log_path, "ab")
        self.proc = subprocess.Popen(self.argv, cwd=REPO_ROOT, env=self.env(), stdout=log,
                                     stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
        return self.proc

    def start(self) -> httpx.Client:
        self.spawn()
        assert self.proc is not None
        headers = {"Authorization": f"Bearer {self.settings.token}"} if self.settings.token else {}
        client = httpx.Client(base_url=f"http://127.0.0.1:{self.settings.port}", timeout=30, headers=headers)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if client.get("/api/health").status_code == 200:
                    return client
            except httpx.TransportError:
                time.sleep(0.2)
            assert self.proc.poll() is None, self.log_path.read_text()[-3000:]
        raise RuntimeError(f"server did not start: {self.log_path.read_text()[-3000:]}")

    def kill(self) -> None:
        """SIGKILL the server process (its workers notice and exit on their own)."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)


@dataclass
class SSE:
    """One parsed server-sent event."""

    event: str
    data: Any
    id: str | None


def sse_events(response: httpx.Response) -> Iterator[SSE]:
    """Parse a ``text/event-stream`` response into events as they arrive (keep-alive comments skipped)."""
    event, data, eid = "message", [], None
    for line in response.iter_lines():
        if line == "":
            if data:
                yield SSE(event, json.loads("\n".join(data)), eid)
            event, data, eid = "message", [], None
        elif line.startswith(":"):
            continue
        else:
            name, _, value = line.partition(":")
            value = value.removeprefix(" ")
            if name == "event":
                event = value
            elif name == "data":
                data.append(value)
            elif name == "id":
                eid = value


def stored_counts(database_url: str, run_id: int) -> tuple[int, int, int]:
    """(metric, episode, artifact) rows the dashboard's database holds for ``run_id``."""
    from server.db import make_engine, read_session

    engine = make_engine(database_url)
    with read_session(engine) as s:
        c = s.connection()
        got = tuple(int(c.exec_driver_sql(f"SELECT count(*) FROM {t} WHERE run_id = ?", (run_id,)).scalar() or 0)
                    for t in ("metric", "episode", "artifact"))  # fmt: skip
    engine.dispose()
    return got  # type: ignore[return-value]
