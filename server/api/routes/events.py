"""Server-sent events: status changes, progress and new metrics, resumable with Last-Event-ID."""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request
from fastapi.sse import EventSourceResponse, ServerSentEvent

from server.api.deps import INT64_MAX, HubDep, RunDep, is_head

router = APIRouter(tags=["events"])

KINDS = "status, progress, metrics, episode, artifact, deleted"


def resume_from(
    last_event_id: Annotated[str | None, Header()] = None,
    since: Annotated[
        int | None, Query(ge=0, le=INT64_MAX, description="Replay after this event id (as Last-Event-ID).")
    ] = None,
) -> int | None:
    """The event id to replay after: the ``Last-Event-ID`` header, else ``?since=``, else none."""
    if last_event_id is None:
        return since
    try:
        value = int(last_event_id)
    except ValueError:
        value = -1
    if not 0 <= value <= INT64_MAX:
        raise HTTPException(
            400, detail=f"Last-Event-ID {last_event_id[:40]!r}: expected an event id (0 to {INT64_MAX})"
        )
    return value


def event_kinds(
    kinds: Annotated[str | None, Query(description=f"Comma-separated subset of: {KINDS}.")] = None,
) -> set[str] | None:
    """The event kinds asked for (all when none)."""
    return {k.strip() for k in kinds.split(",") if k.strip()} if kinds else None


ResumeDep = Annotated[int | None, Depends(resume_from)]
KindsDep = Annotated[set[str] | None, Depends(event_kinds)]


@router.get("/events", response_class=EventSourceResponse)
async def all_events(
    request: Request, hub: HubDep, resume: ResumeDep, kinds: KindsDep
) -> AsyncIterator[ServerSentEvent]:
    """Every run's events."""
    if is_head(request):  # the headers only: no subscription to the hub
        return
    async for ev in hub.stream(run_id=None, last_event_id=resume, kinds=kinds):
        yield ev


@router.get("/runs/{run_id}/events", response_class=EventSourceResponse)
async def run_events(
    request: Request, run: RunDep, hub: HubDep, resume: ResumeDep, kinds: KindsDep
) -> AsyncIterator[ServerSentEvent]:
    """One run's events, starting with a `status` event of where it stands now."""
    if is_head(request):  # the headers only: no subscription to the hub
        return
    yield ServerSentEvent(event="status", data={"run_id": run.id, "status": run.status, "error": run.error,
                                                "attempts": run.attempts, "snapshot": True})  # fmt: skip
    async for ev in hub.stream(run_id=run.id, last_event_id=resume, kinds=kinds):
        yield ev
