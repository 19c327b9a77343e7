"""The comparison table (runs grouped by env, input, n, m, ω; mean ± std over seeds; paper numbers)."""

from __future__ import annotations

import re
from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import PlainTextResponse, Response
from sqlalchemy import Engine
from starlette.concurrency import run_in_threadpool

from server.api import cache
from server.api.deps import INT64_MAX, FieldError
from server.compare import CompareTable, to_csv
from server.compare_cache import CACHE
from server.store import crud
from server.store.db import read_session

# one ``ids`` item: run ids (1 to 18 digits, no leading zero: each within int64) separated by commas,
# empty items and spaces allowed; the OpenAPI schema documents this very pattern (issue 35: int()
# also took "1_0", "+3" and other digits, which the schema did not promise)
ID = r"[1-9][0-9]{0,17}"
IDS_LIST = re.compile(rf"\s*({ID})?\s*(,\s*({ID})?\s*)*")

router = APIRouter(prefix="/compare", tags=["compare"])


@router.get(
    "",
    response_model=CompareTable,
    responses={200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                     "description": "The table as JSON, or as CSV with format=csv."}},
)  # fmt: skip
async def read_compare(
    request: Request,
    group: Annotated[
        list[str], Query(description="Groups to compare (repeat or comma-separate); rows stay per group.")
    ] = [],  # noqa: B006
    ids: Annotated[
        list[str],
        Query(
            description="Run ids (repeat or comma-separate).",
            json_schema_extra={"items": {"type": "string", "pattern": f"^{IDS_LIST.pattern}$"}},
        ),
    ] = [],  # noqa: B006
    format: Literal["json", "csv"] = "json",
) -> Response:
    """Succeeded runs of groups (or ids) aggregated per setting, beside the paper's figures."""
    if not all(IDS_LIST.fullmatch(item) for item in ids):  # the schema's pattern, so the two agree
        raise FieldError("ids", f"{','.join(ids)[:100]!r}: expected run ids, e.g. ids=3,4")
    wanted = [int(i) for item in ids for i in item.split(",") if i.strip()]
    if any(not 1 <= i <= INT64_MAX for i in wanted):
        raise FieldError("ids", f"run ids lie between 1 and {INT64_MAX}")
    if format == "csv":  # a download: computed in the thread pool
        text = await run_in_threadpool(_compare, request.app.state.engine, group, wanted, True)
        return PlainTextResponse(
            text,
            media_type="text/csv",
            headers={"Content-Disposition": f'attachment; filename="{csv_filename(group, wanted)}"'},
        )
    # a table already computed is sent from the event loop; a new one (the bootstrap: up to seconds)
    # is computed in the thread pool, so an unseen group or id list never holds the other requests
    body = await cache.answer(request, _cached_compare, request.app.state.engine, group, wanted)
    if body is None:
        body = await run_in_threadpool(_compare, request.app.state.engine, group, wanted, False)
    return Response(body, media_type="application/json")


def _cached_compare(engine: Engine, group: list[str], ids: list[int]) -> bytes | None:
    """The table's JSON if it is kept (server/compare_cache.py), else None: no bootstrap here."""
    with read_session(engine) as session:
        return CACHE.cached_json(session, groups=crud.split_groups(session, group), ids=ids)


def _compare(engine: Engine, group: list[str], ids: list[int], csv: bool) -> bytes | str:
    """The table as CSV text, or its JSON (encoded once per table): compare(), memoised on its exact
    inputs (server/compare_cache.py), in one read transaction."""
    with read_session(engine) as session:
        groups = crud.split_groups(session, group)
        if csv:
            return to_csv(CACHE.table(session, groups=groups, ids=ids))
        return CACHE.json(session, groups=groups, ids=ids)


def csv_filename(groups: list[str], ids: list[int]) -> str:
    """The CSV's saved name, the one the Compare page's link shows (web/src/pages/compare.ts's
    csvName): ``compare-ids-3-4.csv``, ``compare-sweepw+table2.csv``, ``compare-all.csv``."""
    names = [g for item in groups for g in item.split(",") if g.strip()]
    label = "ids-" + "-".join(map(str, ids)) if ids else "+".join(names) if names else "all"
    return "compare-" + re.sub(r"[^A-Za-z0-9_.+-]+", "_", label)[:120] + ".csv"
