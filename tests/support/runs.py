"""Helpers of the job tests: a run that keeps iterating, waiting on a condition, a worker's pid,
the metric rows a database holds and the points its event log announces."""

from __future__ import annotations

import os
import sqlite3
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx

from tests.support.server import TINY, Live, sse_events


def long_run(iterations: int, **extra: Any) -> dict[str, Any]:
    """A run that keeps iterating for a while (checkpoint every 2 iterations)."""
    budget = {**TINY["budget"], "iterations": iterations, "checkpoint_every": 2, "eval_every": 0}
    return {**TINY, "budget": budget, **extra}


def metric_count(client: httpx.Client, run_id: int) -> int:
    series = client.get(f"/api/runs/{run_id}/metrics").json()["series"]
    return sum(len(s["steps"]) for s in series.values())


def wait_for(cond: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def worker_pid(live: Live, run_id: int) -> int:
    """The pid of a run's worker once it is running and recorded."""
    live.wait_status(run_id, {"running"}, 60)
    return int(wait_for(lambda: live.client.get(f"/api/runs/{run_id}").json()["worker"], 30, "a worker pid"))


def pid_alive(pid: int) -> bool:
    """Whether the process still runs: a zombie (exited, its parent gone and the new one — here PID 1
    of the machine, which reaps late — not yet reaping it) has exited."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True  # no /proc (or it went meanwhile): kill(0) said it was there
    return state not in ("Z", "X")


def metric_rows(db: Path, run_id: int) -> list[tuple[str, int]]:
    with sqlite3.connect(db) as conn:
        return conn.execute("SELECT key, step FROM metric WHERE run_id = ?", (run_id,)).fetchall()


def event_points(client: httpx.Client, run_id: int) -> list[tuple[str, int]]:
    """Every metric point the event log announces for a run, replayed from its start over SSE."""
    points: list[tuple[str, int]] = []
    with client.stream("GET", f"/api/runs/{run_id}/events", params={"since": 0, "kinds": "metrics"}) as r:
        for ev in sse_events(r):
            if ev.event == "ready":
                break
            if ev.event == "metrics":
                points += [(p[0], int(p[1])) for p in ev.data["points"]]
    return points
