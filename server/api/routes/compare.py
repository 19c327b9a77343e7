"""The comparison table (runs grouped by env, input, n, m, ω; mean ± std over seeds; paper numbers)."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query
from fastapi.responses import PlainTextResponse, Response

from server import crud
from server.api.deps import INT64_MAX, FieldError, SessionDep
from server.compare import CompareTable, to_csv
from server.compare_cache import CACHE

router = APIRouter(prefix="/compare", tags=["compare"])


@router.get(
    "",
    response_model=CompareTable,
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                     "description": "The table as JSON, or as CSV with format=csv."}},
)  # fmt: skip
def read_compare(
    session: SessionDep,
    group: Annotated[
        list[str], Query(description="Groups to compare (repeat or comma-separate); rows stay per group.")
    ] = [],  # noqa: B006
    ids: Annotated[list[str], Query(description="Run ids (repeat or comma-separate).")] = [],  # noqa: B006
    format: Literal["json", "csv"] = "json",
) -> Response | CompareTable:
    """Succeeded runs of groups (or ids) aggregated per setting, beside the paper's figures."""
    try:
        wanted = [int(i) for item in ids for i in item.split(",") if i.strip()]
    except ValueError:
        raise FieldError("ids", f"{','.join(ids)[:100]!r}: expected run ids, e.g. ids=3,4") from None
    if any(not 1 <= i <= INT64_MAX for i in wanted):
        raise FieldError("ids", f"run ids lie between 1 and {INT64_MAX}")
    groups = crud.split_groups(session, group)
    table = CACHE.table(session, groups=groups, ids=wanted)  # compare(), memoised on its exact inputs
    if format == "csv":
        return PlainTextResponse(
            to_csv(table),
            media_type="text/csv",
            headers={"Content-Disposition": 'attachment; filename="compare.csv"'},
        )
    return table
