"""A sweep group's sensitivity: one final metric against ω (a line per (n, m)) or against n − m."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Path, Query

from april.metrics import FINAL_LEN
from server.api.deps import FieldError, SessionDep
from server.compare import Sensitivity, SensitivityX, UnknownGroup, UnknownMetric, sensitivity

router = APIRouter(prefix="/sweeps", tags=["compare"])


@router.get("/{group:path}/sensitivity")
def read_sensitivity(
    session: SessionDep,
    group: Annotated[str, Path(min_length=1, max_length=200, description="The sweep's group name.")],
    metric: Annotated[
        str,
        Query(min_length=1, max_length=200, description="A final metric key (GET /api/metrics/catalogue)."),
    ] = FINAL_LEN,
    x: Annotated[
        SensitivityX, Query(description="omega: a line per (n, m); n_minus_m: a line per ω.")
    ] = "omega",
) -> Sensitivity:
    """The group's succeeded runs grouped by x: per point the mean over seeds and its 95% interval."""
    try:
        return sensitivity(session, group=group, metric=metric, x=x)
    except UnknownGroup as e:
        raise HTTPException(status_code=404, detail=str(e)) from None
    except UnknownMetric as e:
        raise FieldError("metric", str(e)) from None
