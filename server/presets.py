"""The paper's table rows as launchable presets, and the published number per row.

The rows and their budgets come from :mod:`april.reproduce` (``ROWS``, ``row_config``), the one
place they are written down, so a preset launched from the dashboard trains exactly what
``april reproduce`` trains for that row. Departure: ``april reproduce`` trains the s̄ policy once
and re-evaluates it for the ``gt`` row; a dashboard preset is one independent run per row, so the
``gt`` row is a plain ``input=gt`` run. A row's key is (env, RL input, n, m, ω) with n, m, ω None
for ground-truth input, the key :mod:`server.compare` groups runs by.
"""

from __future__ import annotations

from pydantic import BaseModel

from april.config import RunConfig
from april.reproduce import ROWS, Row, row_config

RowKey = tuple[str, str, int | None, int | None, float | None]


class Preset(BaseModel):
    """One paper row as a launchable config."""

    id: str
    table: int
    label: str
    paper_avg_len: float
    config: RunConfig


def row_key(env: str, input: str, n: int | None, m: int | None, omega: float | None) -> RowKey:
    """The comparison key; perception fields are dropped for ground-truth input."""
    if input == "gt":
        return (env, input, None, None, None)
    return (env, input, n, m, None if omega is None else round(float(omega), 6))


PAPER: dict[RowKey, tuple[int, float]] = {
    row_key(r.env, r.input, r.n, r.m, r.omega): (r.table, r.paper) for r in ROWS
}


def preset_config(row: Row, seed: int = 0) -> RunConfig:
    """The RunConfig of one row as its own dashboard run (group ``table<N>``)."""
    tree = row_config(row, seed, quick=False).model_dump(mode="json")
    tree.update(name=f"t{row.table} {row.env} {row.label}", group=f"table{row.table}", input=row.input)
    return RunConfig.model_validate(tree)


def presets() -> list[Preset]:
    """Every row of Tables 2 and 3."""
    return [
        Preset(
            id=f"table{r.table}-row{i + 1}",
            table=r.table,
            label=f"Table {r.table}: {r.env}, {r.label}",
            paper_avg_len=r.paper,
            config=preset_config(r),
        )  # fmt: skip
        for i, r in enumerate(ROWS)
    ]


def table_presets(name: str) -> list[Preset]:
    """The rows of ``table2`` or ``table3``."""
    tables = {"table2": 2, "table3": 3}
    if name not in tables:
        raise ValueError(f"preset {name!r}: unknown; use one of {', '.join(tables)}")
    return [p for p in presets() if p.table == tables[name]]
