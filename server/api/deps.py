"""Request dependencies: the database session, the engine (for writes), settings, the run by id."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, HTTPException, Path, Request
from sqlalchemy import Engine

from server.events import EventHub
from server.models import Run
from server.settings import Settings
from server.store import crud
from server.store.db import Session, read_session

INT64_MAX = 2**63 - 1  # SQLite's INTEGER: a larger id, offset or step is refused (422), not sent to it


class FieldError(HTTPException):
    """422 about one request field: answered as ``detail: [{type, loc, msg, field, reason}]`` like a
    validation error (``server.main._http_error``)."""

    def __init__(self, field: str, reason: str) -> None:
        super().__init__(status_code=422, detail=reason)
        self.field = field


RunId = Annotated[int, Path(ge=1, le=INT64_MAX, description="A run id.")]
# On a HEAD request's scope while it is answered as a GET (server.main.HeadAsGet).
HEAD_SCOPE_KEY = "april.head"


def is_head(request: Request) -> bool:
    """Whether this GET is a HEAD whose body nobody reads (an event stream then sends none)."""
    return bool(request.scope.get(HEAD_SCOPE_KEY))


def get_db(request: Request) -> Iterator[Session]:
    """A read session on the app's engine (writes go through ``server.store.db.write_session``)."""
    with read_session(request.app.state.engine) as session:
        yield session


def get_engine(request: Request) -> Engine:
    return request.app.state.engine


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_hub(request: Request) -> EventHub:
    return request.app.state.hub


SessionDep = Annotated[Session, Depends(get_db)]
EngineDep = Annotated[Engine, Depends(get_engine)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
HubDep = Annotated[EventHub, Depends(get_hub)]


def get_run_or_404(run_id: RunId, session: SessionDep) -> Run:
    """The run with this id, or 404 naming it."""
    run = crud.get_run(session, run_id=run_id)
    if run is None:
        raise HTTPException(status_code=404, detail=f"run {run_id} not found")
    return run


RunDep = Annotated[Run, Depends(get_run_or_404)]


def wake_dispatcher(request: Request) -> None:
    """Ask the dispatcher (if this server runs one) to tick now."""
    dispatcher = getattr(request.app.state, "dispatcher", None)
    if dispatcher is not None:
        dispatcher.wake()
