"""Runs: create (queue), list with filters, read, cancel, retry, delete."""

from __future__ import annotations

import json
import math
import re
import shutil
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from server.api import cache
from server.api.deps import INT64_MAX, EngineDep, FieldError, RunDep, RunId, SettingsDep, wake_dispatcher
from server.models import JSON_INT_MAX, TERMINAL, RunPublic, RunsPublic, RunStatus
from server.presets import RunRequest
from server.store import crud
from server.store.db import write_session

PARAM_PATH = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*|\[[0-9]{1,4}\])*")
# what the schema says of a ``param`` item: a dotted path, then ``=`` (issue 35: it said any string;
# the value's own checks — a JSON scalar, finite — are the route's)
PARAM_ITEM = rf"^\s*{PARAM_PATH.pattern}\s*="

router = APIRouter(prefix="/runs", tags=["runs"])


@router.post("", status_code=201)
def create_run(body: RunRequest, engine: EngineDep, request: Request) -> RunPublic:
    """Validate a RunConfig, store it and queue it. ``preset`` (default, v1, quick: april.recipes) lays a named
    recipe under the fields given; an unknown one is refused (422 at ``preset``)."""
    cfg = body.resolve()
    with write_session(engine) as session:
        run = crud.create_run(session, cfg=cfg)
        public = crud.to_public(run)
    wake_dispatcher(request)
    return public


@router.get("", response_model=RunsPublic)
async def list_runs(
    request: Request,
    status: Annotated[list[RunStatus], Query(description="Any of these states.")] = [],  # noqa: B006
    env: str | None = None,
    input: str | None = None,
    group: str | None = None,
    n: Annotated[int | None, Query(ge=-INT64_MAX, le=INT64_MAX)] = None,
    m: Annotated[int | None, Query(ge=-INT64_MAX, le=INT64_MAX)] = None,
    omega: Annotated[float | None, Query(allow_inf_nan=False)] = None,
    name: Annotated[str | None, Query(description="Substring of the run name.")] = None,
    param: Annotated[
        list[str],
        Query(
            description="Any config field by dotted path: `a2c.lr=0.001` (JSON value).",
            json_schema_extra={"items": {"type": "string", "pattern": PARAM_ITEM}},
        ),  # fmt: skip
    ] = [],  # noqa: B006
    sort: Annotated[Literal[crud.SORTABLE], Query()] = "id",  # type: ignore[valid-type]  # a Literal of the sortable columns
    order: Literal["asc", "desc"] = "desc",
    offset: Annotated[int, Query(ge=0, le=INT64_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 50,
    config: Annotated[
        bool, Query(description="Include each run's config (false: null, a much smaller list).")
    ] = True,
) -> Response:
    """A filtered, sorted page of runs and the total matching."""
    params = dict(parse_param(item) for item in param)
    body = await cache.answer(  # RunsPublic, built as text in crud (one read transaction)
        request, cache.runs_body, request.app.state.engine, status=[str(s) for s in status], env=env, input=input,
        group=group, n=n, m=m, omega=omega, name=name, params=params, sort=sort, descending=order == "desc",
        offset=offset, limit=limit, config=config,
    )  # fmt: skip
    return Response(body, media_type="application/json")


def parse_param(item: str) -> tuple[str, Any]:
    """``a2c.lr=0.001`` → ("a2c.lr", 0.001): a dotted config path (list items as ``[i]``) and a JSON
    scalar (a string when it is not JSON); 422 naming the problem otherwise."""
    if "=" not in item:
        raise FieldError("param", f"{item[:100]!r}: expected path=value, e.g. perception.omega=0.5")
    path, raw = (p.strip() for p in item.split("=", 1))
    if not PARAM_PATH.fullmatch(path):
        raise FieldError("param", f"{path[:100]!r}: expected a dotted config field, e.g. a2c.lr")
    try:
        value = json.loads(raw)
    except (json.JSONDecodeError, RecursionError):
        value = raw
    if isinstance(value, dict | list):
        raise FieldError(
            "param", f"{path}: compare with a number, string, true, false or null, not {raw[:60]}"
        )
    if isinstance(value, float) and not math.isfinite(value):
        raise FieldError("param", f"{path}: {raw[:40]} is not a finite number")
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > INT64_MAX:
        value = float(value)  # SQLite compares it as a REAL (an integer this large cannot be stored)
    return path, value


@router.get("/{run_id}", response_model=RunPublic)
async def read_run(run_id: RunId, request: Request) -> Response:
    """One run."""
    body = await cache.answer(request, cache.run_body, request.app.state.engine, run_id=run_id)
    if body is None:
        raise HTTPException(status_code=404, detail=f"run {run_id} not found")
    return Response(body, media_type="application/json")  # RunPublic, built as text in crud


class CancelMany(BaseModel):
    """Runs to cancel: by id, by group, or both (every run that matches either); at least one of them
    (the schema says so too: issue 35)."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"anyOf": [{"required": ["ids"], "properties": {"ids": {"minItems": 1}}},
                                     {"required": ["group"], "properties": {"group": {"type": "string"}}}]},
    )  # fmt: skip
    ids: list[Annotated[int, Field(ge=1, le=JSON_INT_MAX)]] = Field(default_factory=list, max_length=10_000)
    group: str | None = Field(None, min_length=1, max_length=200)


class CancelManyResult(BaseModel):
    """``cancelled``: the runs cancelled now (queued) or told to stop (running); ``skipped``: those
    that had already ended."""

    cancelled: list[int]
    skipped: list[int]


@router.post("/cancel")
def cancel_runs(body: CancelMany, engine: EngineDep, request: Request) -> CancelManyResult:
    """Cancel a selection or a whole group in one call, queued runs first (a reproduce group of 12
    runs is one click, and cancelling its running run does not start the next one of the group)."""
    if not body.ids and body.group is None:
        raise FieldError("ids", "give run ids, a group, or both")
    with write_session(engine) as session:
        cancelled, skipped = crud.cancel_many(session, run_ids=body.ids, group=body.group)
    if not cancelled and not skipped:
        raise HTTPException(404, detail="no run matches those ids or that group")
    wake_dispatcher(request)
    return CancelManyResult(cancelled=cancelled, skipped=skipped)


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
