"""The embedded 3-D viewer's control route: switch an open viewer tab to another episode in place.

The Run page names its viewer iframe (``?tab=…``, see ``server/viewer/app.py``) and, when an episode's
"view" button is pressed, posts here instead of reloading the iframe; the viewer's session for that
tab loads the episode into the scene it already has (no reload: 44 s on a busy machine before).
"""

from __future__ import annotations

from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, HTTPException, Request
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import SessionDep
from server.models import JSON_INT_MAX
from server.store import crud

router = APIRouter(prefix="/viewer", tags=["meta"])


class ViewerShow(BaseModel):
    """Which open viewer tab shows what."""

    model_config = ConfigDict(extra="forbid")

    tab: Annotated[
        str,
        Field(
            pattern=r"^[A-Za-z0-9_-]{8,64}$",
            description="The tab's name, as in the viewer URL's `?tab=` (8-64 letters, digits, - or _).",
        ),
    ]
    run: Annotated[int, Field(ge=1, le=JSON_INT_MAX, description="The run to show.")]
    episode: Annotated[
        int | None,
        Field(ge=1, le=JSON_INT_MAX, description="One of the run's episode ids; none: its default episode."),
    ] = None


class ViewerShown(BaseModel):
    """``shown``: the open tab switched; ``pending``: the tab has not connected yet and opens there."""

    status: Literal["shown", "pending"]
    run: int
    episode: int | None


@router.post("/show")
async def show(body: ViewerShow, session: SessionDep, request: Request) -> ViewerShown:
    """Switch the viewer tab ``tab`` to ``run``'s ``episode`` without reloading it (module doc)."""
    handle = getattr(request.app.state, "viewer", None)
    if handle is None:  # the server's state, not a fault: a 409 the page answers by saying so
        why = getattr(request.app.state, "viewer_reason", "not started")
        raise HTTPException(
            409, detail=f"the 3-D viewer is not running ({why}): there is no open viewer to switch"
        )
    if crud.get_run(session, run_id=body.run) is None:
        raise HTTPException(404, detail=f"run {body.run} not found")
    if body.episode is not None:
        if crud.get_episode(session, run_id=body.run, episode_id=body.episode) is None:
            raise HTTPException(404, detail=f"episode {body.episode} is not one of run {body.run}'s episodes")
    shown = await anyio.to_thread.run_sync(handle.app.show, body.tab, body.run, body.episode)
    return ViewerShown(status="shown" if shown else "pending", run=body.run, episode=body.episode)
