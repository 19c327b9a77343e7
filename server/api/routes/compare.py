"""The comparison table (runs grouped by env, input, n, m, ω; mean ± std over seeds; paper numbers)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import PlainTextResponse, Response

from server.api.deps import SessionDep
from server.compare import CompareTable, compare, to_csv

router = APIRouter(prefix="/compare", tags=["compare"])


@router.get("", response_model=CompareTable)
def read_compare(
    session: SessionDep,
    group: str | None = None,
    ids: Annotated[list[str], Query(description="Run ids (repeat or comma-separate).")] = [],  # noqa: B006
    format: Literal["json", "csv"] = "json",
) -> Response | CompareTable:
    """Succeeded runs of a group (or ids) aggregated per setting, beside the paper's figures."""
    wanted = [int(i) for item in ids for i in item.split(",") if i.strip()]
    table = compare(session, group=group, ids=wanted)
    if format == "csv":
        return PlainTextResponse(
            to_csv(table),
            media_type="text/csv",
            headers={"Content-Disposition": 'attachment; filename="compare.csv"'},
        )
    return table
