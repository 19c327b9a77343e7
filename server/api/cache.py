"""Answers of the read routes the dashboard polls, as bytes, and the metrics answers memoised
(issue 23's load: 50 clients polling while runs execute).

Each function here is the whole of one request's blocking work (one trip to the thread pool, one
read transaction): the route only validates its parameters and sends the bytes back.

``GET /api/runs/{id}/metrics`` is memoised in a :class:`BodyCache` on the app (``app.state.bodies``)
under a key that provably changes whenever the answer could: the run's newest event id
(:func:`server.store.crud.run_change_mark`) — every write of a run's metric rows appends an event of that
run in the same transaction, and event ids are never reused — together with the request's keys,
``since_step`` and ``max_points``. The mark and the series are read in one transaction, so a body is
stored under the mark of the snapshot it was read from. A run with no event left (pruned) is never
memoised. A finished run's metrics are thus read once; a running run's at most once per batch its
worker writes.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import Any, TypeVar

from fastapi import Request
from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool

from server.store import crud

T = TypeVar("T")
MAX_BYTES = 64 << 20  # of bodies kept, least recently used dropped first
MAX_BODY_BYTES = 8 << 20  # a larger answer (a long series asked for in full) is not kept


class BodyCache:
    """An LRU of response bodies bounded by their total size; thread-safe."""

    def __init__(self, max_bytes: int = MAX_BYTES, max_body_bytes: int = MAX_BODY_BYTES) -> None:
        self.max_bytes, self.max_body_bytes = max_bytes, max_body_bytes
        self._bodies: OrderedDict[Hashable, bytes] = OrderedDict()
        self._bytes = 0
        self._lock = threading.Lock()
        self.hits = self.misses = 0

    def get(self, key: Hashable) -> bytes | None:
        with self._lock:
            body = self._bodies.get(key)
            if body is None:
                self.misses += 1
            else:
                self._bodies.move_to_end(key)
                self.hits += 1
            return body

    def put(self, key: Hashable, body: bytes) -> None:
        if len(body) > self.max_body_bytes:
            return
        with self._lock:
            old = self._bodies.pop(key, None)
            self._bytes += len(body) - (len(old) if old is not None else 0)
            self._bodies[key] = body
            while self._bytes > self.max_bytes and self._bodies:
                _, dropped = self._bodies.popitem(last=False)
                self._bytes -= len(dropped)

    def __len__(self) -> int:
        return len(self._bodies)


async def answer(request: Request, fn: Callable[..., T], *args: Any, **kw: Any) -> T:
    """``fn(*args, **kw)``, a polled read's whole blocking work: on the event loop itself when
    ``inline_reads`` (the default: one short read transaction costs less than the trip to a thread
    and back), else in the thread pool."""
    settings = getattr(request.app.state, "settings", None)
    if settings is not None and settings.inline_reads:
        return fn(*args, **kw)
    return await run_in_threadpool(fn, *args, **kw)


def metrics_body(
    engine: Engine,
    cache: BodyCache | None,
    *,
    run_id: int,
    keys: Sequence[str] = (),
    since_step: int | None = None,
    max_points: int | None = None,
) -> bytes | None:
    """The JSON of a :class:`~server.models.MetricsPublic` for ``GET /api/runs/{id}/metrics``, or
    None when there is no such run; memoised in ``cache`` under the run's change mark (module doc)."""
    with engine.connect() as conn:  # one transaction: the mark and the series of one snapshot
        exists, mark = crud.run_change_mark(conn, run_id=run_id)
        if not exists:
            return None
        key = ("metrics", run_id, mark, tuple(keys), since_step, max_points)
        if cache is not None and mark is not None:
            body = cache.get(key)
            if body is not None:
                return body
        series, last, downsampled = crud.read_metrics_json(
            conn, run_id=run_id, keys=keys, since_step=since_step, max_points=max_points
        )
    # Assembled as text: SQLite already wrote the arrays (see crud.read_metrics_json).
    body = (
        f'{{"run_id":{run_id},"series":{series},"last_step":{json.dumps(last)},'
        f'"downsampled":{json.dumps(downsampled)}}}'
    ).encode()
    if cache is not None and mark is not None:
        cache.put(key, body)
    return body


def run_body(engine: Engine, *, run_id: int) -> bytes | None:
    """The JSON of a :class:`~server.models.RunPublic` for ``GET /api/runs/{id}``, or None."""
    with engine.connect() as conn:
        text = crud.run_json(conn, run_id=run_id)
    return None if text is None else text.encode()


def runs_body(engine: Engine, **query: object) -> bytes:
    """The JSON of a :class:`~server.models.RunsPublic` for ``GET /api/runs`` (:func:`server.store.crud.list_runs_json`)."""
    with engine.connect() as conn:  # the count and the page of one snapshot
        return crud.list_runs_json(conn, **query).encode()  # type: ignore[arg-type]  # the route passes list_runs_json's keywords
