"""Server-sent events: one poller reads the event table and fans new rows out to every client.

Workers write events (metric batches, progress, status) in other processes, so the database is the
bus (a metric point is stored once, in ``metric``; its event names it and is filled from there): :class:`EventHub` polls ``event`` for rows past the last id every ``poll_s`` seconds (one
cheap indexed query however many clients listen) and puts them on each subscriber's queue. A
client that reconnects with ``Last-Event-ID`` first gets the rows it missed from the table, then
the live ones, with duplicates dropped by id.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import AsyncIterator
from dataclasses import dataclass

import anyio
from fastapi.sse import ServerSentEvent
from sqlalchemy import Engine

from server.store import crud
from server.store.db import read_session

log = logging.getLogger(__name__)
DELETED = "deleted"  # the last event of a run's stream (server.store.crud.delete_run)


@dataclass(frozen=True)
class Item:
    """One event as streamed: id, run, kind and its JSON payload (as stored; a ``metrics`` event's
    points as SQLite assembles them from the rows, :func:`server.store.crud.events_after`)."""

    id: int
    run_id: int | None
    kind: str
    raw: str

    def sse(self) -> ServerSentEvent:
        return ServerSentEvent(id=str(self.id), event=self.kind, raw_data=self.raw)


class EventHub:
    """Polls the event table and broadcasts to subscriber queues."""

    def __init__(self, engine: Engine, poll_s: float = 0.05, queue_size: int = 10_000) -> None:
        self.engine, self.poll_s, self.queue_size = engine, poll_s, queue_size
        self._subs: set[asyncio.Queue[Item | None]] = set()
        self._last = 0
        self._task: asyncio.Task[None] | None = None
        self.closing = False

    def _fetch(self, after: int, run_id: int | None = None, limit: int = 2000) -> list[Item]:
        """Up to ``limit`` events after ``after``; an emptied ``metrics`` event comes as kind ``""``
        (its id still moves the cursor, nothing is sent for it)."""
        with read_session(self.engine) as session:
            rows = crud.events_after(session, after_id=after, run_id=run_id, limit=limit)
        return [Item(r.id, r.run_id, r.kind if r.data is not None else "", r.data or "") for r in rows]

    def _newest(self) -> int:
        with read_session(self.engine) as session:
            return crud.last_event_id(session)

    async def start(self) -> None:
        self._last = await anyio.to_thread.run_sync(self._newest)
        self._task = asyncio.create_task(self._poll(), name="april-event-hub")

    def close_streams(self) -> None:
        """End every open stream (the server is shutting down; clients reconnect with Last-Event-ID)."""
        self.closing = True
        for q in list(self._subs):
            q.put_nowait(None)

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self.close_streams()

    async def _poll(self) -> None:
        while True:
            try:
                items = await anyio.to_thread.run_sync(self._fetch, self._last)
            except Exception:
                log.exception("event poll failed")
                items = []
            if items:
                self._last = items[-1].id
                items = [it for it in items if it.kind]
                for q in list(self._subs):
                    for it in items:
                        if q.qsize() >= self.queue_size - 1:  # a stalled client: end its stream
                            self._subs.discard(q)
                            q.put_nowait(None)
                            break
                        q.put_nowait(it)
            if len(items) < 2000:
                await asyncio.sleep(self.poll_s)

    async def stream(
        self, *, run_id: int | None, last_event_id: int | None, kinds: set[str] | None = None
    ) -> AsyncIterator[ServerSentEvent]:
        """Events for one run (or all): the missed ones after ``last_event_id``, then live ones. A
        run's stream ends after its ``deleted`` event (sent whatever ``kinds`` asks for)."""
        if self.closing:
            return
        q: asyncio.Queue[Item | None] = asyncio.Queue(self.queue_size + 1)
        self._subs.add(q)
        try:
            # Without Last-Event-ID the stream starts at the newest event in the table (not the
            # hub's last poll), so nothing older than the client's own snapshot is sent as new.
            seen = await anyio.to_thread.run_sync(self._newest) if last_event_id is None else last_event_id
            if last_event_id is not None:
                while True:  # replay from the table, in pages
                    backlog = await anyio.to_thread.run_sync(self._fetch, seen, run_id)
                    for it in backlog:
                        last = run_id is not None and it.kind == DELETED
                        if it.kind and (kinds is None or it.kind in kinds or last):
                            yield it.sse()
                        if last:
                            return
                        seen = it.id
                    if len(backlog) < 2000:
                        break
            yield ServerSentEvent(event="ready", id=str(seen), data={"last_event_id": seen})
            while True:
                it = await q.get()
                if it is None:
                    return
                if it.id <= seen or (run_id is not None and it.run_id != run_id):
                    continue
                seen = it.id
                last = run_id is not None and it.kind == DELETED  # the run is gone: nothing follows
                if kinds is None or it.kind in kinds or last:
                    yield it.sse()
                if last:
                    return
        finally:
            self._subs.discard(q)
