"""The dashboard in a test: in a thread (:class:`ThreadServer`) or a child process (:class:`ServerProcess`,
both shared with the benchmarks: :mod:`benchmarks.process`), a free loopback port, an SSE parser and
the stored-row counts.

Fixtures that build on these live in ``tests/server/conftest.py``; test modules import from here.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import httpx

from april_client.client import parse_sse
from benchmarks.process import Live, ServerProcess, ThreadServer, free_port

__all__ = [
    "TINY",
    "TINY_BUDGET",
    "TINY_EXPLORE",
    "SSE",
    "Live",
    "ServerProcess",
    "ThreadServer",
    "free_port",
    "sse_events",
    "stored_counts",
]

# A run through the whole pipeline (explore, GP, perception, A2C, evaluation) in seconds: its budget
# and exploration, which every tiny run of the tests shares (one monitoring point of 3 episodes: the
# default 20 took 12 s of a perceived run)
TINY_BUDGET: dict[str, Any] = {
    "iterations": 2,
    "imagined_per_iter": 16,
    "updates_per_iter": 2,
    "eval_episodes": 3,
    "eval_every_episodes": 3,
}
TINY_EXPLORE: dict[str, Any] = {"episodes": 2, "perception_episodes": 1}
TINY: dict[str, Any] = {
    "budget": TINY_BUDGET,
    "explore": TINY_EXPLORE,
    "gp": {"train_iters": 5},
    "threads": 1,
}


@dataclass
class SSE:
    """One parsed server-sent event."""

    event: str
    data: Any
    id: str | None


def sse_events(response: httpx.Response) -> Iterator[SSE]:
    """Parse a ``text/event-stream`` response into events as they arrive (keep-alive comments skipped),
    with the client's parser (:func:`april_client.client.parse_sse`)."""
    for event, eid, data in parse_sse(response.iter_lines()):
        if data is not None:
            yield SSE(event, data, eid)


def stored_counts(database_url: str, run_id: int) -> tuple[int, int, int]:
    """(metric, episode, artifact) rows the dashboard's database holds for ``run_id``."""
    from sqlalchemy import func, select

    from server.models import Artifact, Episode, Metric
    from server.store.db import make_engine, read_connection

    engine = make_engine(database_url)
    with read_connection(engine) as c:
        m, e, a = (int(c.execute(select(func.count()).where(t.__table__.c.run_id == run_id)).scalar() or 0)
                   for t in (Metric, Episode, Artifact))  # fmt: skip
    engine.dispose()
    return m, e, a
