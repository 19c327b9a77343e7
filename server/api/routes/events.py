"""Server-sent events: status changes, progress and new metrics, resumable with Last-Event-ID."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Header, HTTPException, Query
from fastapi.sse import EventSourceResponse, ServerSentEvent

from server.api.deps import HubDep, RunDep

router = APIRouter(tags=["events"])

KINDS = "status, progress, metrics, episode, artifact, deleted"


def _last_id(header: str | None, query: int | None) -> int | None:
    if header is None:
        return query
    try:
        return int(header)
    except ValueError:
        raise HTTPException(400, detail=f"Last-Event-ID {header!r}: expected an integer event id") from None


def _kinds(kinds: str | None) -> set[str] | None:
    return {k.strip() for k in kinds.split(",") if k.strip()} if kinds else None


@router.get("/events", response_class=EventSourceResponse)
async def all_events(
    hub: HubDep,
    last_event_id: Annotated[str | None, Header()] = None,
    since: Annotated[int | None, Query(description="Replay after this event id (as Last-Event-ID).")] = None,
    kinds: Annotated[str | None, Query(description=f"Comma-separated subset of: {KINDS}.")] = None,
) -> AsyncIterator[ServerSentEvent]:
    """Every run's events."""
    async for ev in hub.stream(
        run_id=None, last_event_id=_last_id(last_event_id, since), kinds=_kinds(kinds)
    ):
        yield ev


@router.get("/runs/{run_id}/events", response_class=EventSourceResponse)
async def run_events(
    run: RunDep,
    hub: HubDep,
    last_event_id: Annotated[str | None, Header()] = None,
    since: Annotated[int | None, Query(description="Replay after this event id (as Last-Event-ID).")] = None,
    kinds: Annotated[str | None, Query(description=f"Comma-separated subset of: {KINDS}.")] = None,
) -> AsyncIterator[ServerSentEvent]:
    """One run's events, starting with a `status` event of where it stands now."""
    yield ServerSentEvent(event="status", data={"run_id": run.id, "status": run.status, "error": run.error,
                                                "attempts": run.attempts, "snapshot": True})  # fmt: skip
    async for ev in hub.stream(
        run_id=run.id, last_event_id=_last_id(last_event_id, since), kinds=_kinds(kinds)
    ):
        yield ev
