"""Runs: create (queue), list with filters, read, cancel, retry, delete."""

from __future__ import annotations

import json
import shutil
from typing import Annotated, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response

from april.config import RunConfig
from server import crud
from server.api.deps import EngineDep, RunDep, SessionDep, SettingsDep, wake_dispatcher
from server.db import write_session
from server.models import TERMINAL, RunPublic, RunsPublic, RunStatus

router = APIRouter(prefix="/runs", tags=["runs"])


@router.post("", status_code=201)
def create_run(cfg: RunConfig, engine: EngineDep, request: Request) -> RunPublic:
    """Validate a RunConfig, store it and queue it."""
    with write_session(engine) as session:
        run = crud.create_run(session, cfg=cfg)
        public = crud.to_public(run)
    wake_dispatcher(request)
    return public


@router.get("", response_model=RunsPublic)
def list_runs(
    session: SessionDep,
    status: Annotated[list[RunStatus], Query(description="Any of these states.")] = [],  # noqa: B006
    env: str | None = None,
    input: str | None = None,
    group: str | None = None,
    n: int | None = None,
    m: int | None = None,
    omega: float | None = None,
    name: Annotated[str | None, Query(description="Substring of the run name.")] = None,
    param: Annotated[
        list[str], Query(description="Any config field by dotted path: `a2c.lr=0.001` (JSON value).")
    ] = [],  # noqa: B006
    sort: Annotated[Literal[crud.SORTABLE], Query()] = "id",  # type: ignore[valid-type]
    order: Literal["asc", "desc"] = "desc",
    offset: Annotated[int, Query(ge=0)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    config: Annotated[
        bool, Query(description="Include each run's config (false: null, a much smaller list).")
    ] = True,
) -> Response:
    """A filtered, sorted page of runs and the total matching."""
    params = {}
    for item in param:
        if "=" not in item:
            raise HTTPException(422, detail=f"param {item!r}: expected path=value, e.g. perception.omega=0.5")
        path, raw = item.split("=", 1)
        try:
            params[path.strip()] = json.loads(raw)
        except json.JSONDecodeError:
            params[path.strip()] = raw
    body = crud.list_runs_json(
        session, status=[str(s) for s in status], env=env, input=input, group=group, n=n, m=m,
        omega=omega, name=name, params=params, sort=sort, descending=order == "desc",
        offset=offset, limit=limit, config=config,
    )  # fmt: skip
    return Response(body, media_type="application/json")  # RunsPublic, built as text in crud


@router.get("/{run_id}")
def read_run(run: RunDep) -> RunPublic:
    """One run."""
    return crud.to_public(run)


@router.post("/{run_id}/cancel")
def cancel_run(run: RunDep, engine: EngineDep, request: Request) -> RunPublic:
    """Cancel a queued run now, or stop a running one within seconds."""
    if run.status in TERMINAL:
        raise HTTPException(409, detail=f"run {run.id} is already {run.status}; nothing to cancel")
    with write_session(engine) as session:
        fresh = crud.get_run(session, run_id=run.id or 0)
        assert fresh is not None
        public = crud.to_public(crud.request_cancel(session, run=fresh))
    wake_dispatcher(request)
    return public


@router.post("/{run_id}/retry")
def retry_run(run: RunDep, engine: EngineDep, request: Request) -> RunPublic:
    """Re-queue a failed, cancelled or interrupted run (it resumes from its last checkpoint)."""
    if run.status not in (RunStatus.failed, RunStatus.cancelled, RunStatus.interrupted):
        raise HTTPException(409, detail=f"run {run.id} is {run.status}; only failed, cancelled or "
                                        "interrupted runs can be retried")  # fmt: skip
    with write_session(engine) as session:
        fresh = crud.get_run(session, run_id=run.id or 0)
        assert fresh is not None
        public = crud.to_public(crud.retry_run(session, run=fresh))
    wake_dispatcher(request)
    return public


@router.delete("/{run_id}", status_code=204)
def delete_run(run: RunDep, engine: EngineDep, settings: SettingsDep) -> None:
    """Delete a finished or queued run with its metrics, episodes and artifact files."""
    if run.status == RunStatus.running:
        raise HTTPException(
            409, detail=f"run {run.id} is running: cancel it first (POST /api/runs/{run.id}/cancel)"
        )
    with write_session(engine) as session:
        fresh = crud.get_run(session, run_id=run.id or 0)
        if fresh is not None:
            crud.delete_run(session, run=fresh)
    shutil.rmtree(settings.run_dir(run.id or 0), ignore_errors=True)
