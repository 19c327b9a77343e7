"""A run's metric series (columnar, optionally since a step and downsampled)."""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, Query
from fastapi.responses import Response

from server import crud
from server.api.deps import INT64_MAX, EngineDep, RunDep, SessionDep
from server.models import MetricsPublic

router = APIRouter(prefix="/runs/{run_id}", tags=["metrics"])


@router.get("/metrics", response_model=MetricsPublic)
def read_metrics(
    run: RunDep,
    engine: EngineDep,
    keys: Annotated[
        list[str], Query(description="Keys to return (repeat or comma-separate); all if none.")
    ] = [],  # noqa: B006
    since_step: Annotated[
        int | None, Query(ge=-INT64_MAX, le=INT64_MAX, description="Only points with step > since_step.")
    ] = None,
    max_points: Annotated[
        int | None, Query(ge=2, le=1_000_000, description="Stride each series down to this.")
    ] = None,
) -> Response:
    """Metric series of a run by key, ordered by step."""
    wanted = [k for item in keys for k in item.split(",") if k]
    series, last, downsampled = crud.read_metrics_json(
        engine, run_id=run.id or 0, keys=wanted, since_step=since_step, max_points=max_points
    )
    # Assembled as text: SQLite already wrote the arrays (see crud.read_metrics_json).
    body = (
        f'{{"run_id":{run.id},"series":{series},"last_step":{json.dumps(last)},'
        f'"downsampled":{json.dumps(downsampled)}}}'
    )
    return Response(body, media_type="application/json")


@router.get("/metric-keys")
def read_metric_keys(run: RunDep, session: SessionDep) -> list[str]:
    """The distinct metric keys a run has reported."""
    return crud.metric_keys(session, run_id=run.id or 0)
