"""The dashboard in a test: in a thread (:class:`ThreadServer`) or a child process (:class:`ServerProcess`,
shared with the benchmarks), a free loopback port, an SSE parser and the stored-row counts.

Fixtures that build on these live in ``tests/server/conftest.py``; test modules import from here.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx
import uvicorn

from benchmarks.process import ServerProcess, free_port
from server.main import AprilServer, create_app
from server.settings import Settings

__all__ = ["TINY", "SSE", "Live", "ServerProcess", "ThreadServer", "free_port", "sse_events", "stored_counts"]

# A run through the whole pipeline (explore, GP, perception, A2C, evaluation) in seconds.
TINY: dict[str, Any] = {
    "budget": {"iterations": 2, "imagined_per_iter": 16, "updates_per_iter": 2, "eval_episodes": 3},
    "explore": {"episodes": 2, "perception_episodes": 1},
    "gp": {"train_iters": 5},
    "threads": 1,
}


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
