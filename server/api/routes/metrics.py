"""A run's metric series (columnar, optionally since a step and downsampled)."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request
from fastapi.responses import Response

from server.api import cache
from server.api.deps import INT64_MAX, RunDep, RunId, SessionDep
from server.models import MetricsPublic
from server.store import crud

router = APIRouter(prefix="/runs/{run_id}", tags=["metrics"])


@router.get("/metrics", response_model=MetricsPublic)
async def read_metrics(
    run_id: RunId,
    request: Request,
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
    body = await cache.answer(  # memoised while the run writes no metrics (server/api/cache.py)
        request, cache.metrics_body, request.app.state.engine, getattr(request.app.state, "bodies", None),
        run_id=run_id, keys=wanted, since_step=since_step, max_points=max_points,
    )  # fmt: skip
    if body is None:
        raise HTTPException(status_code=404, detail=f"run {run_id} not found")
    return Response(body, media_type="application/json")


@router.get("/metric-keys")
def read_metric_keys(run: RunDep, session: SessionDep) -> list[str]:
    """The distinct metric keys a run has reported."""
    return crud.metric_keys(session, run_id=run.id or 0)
