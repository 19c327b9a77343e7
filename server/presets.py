"""The paper's table rows (DESIGN.md): one RunConfig preset per row, and its published number.

Table 2 is `reach`, Table 3 `reach_obstacle`; the figure is the average episode length on the test
episodes (lower is better). A row's key is (env, RL input, n, m, ω) with n, m, ω None for
ground-truth input, the same key :mod:`server.compare` groups runs by.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel

from april.config import RunConfig

RowKey = tuple[str, str, int | None, int | None, float | None]


class Preset(BaseModel):
    """One paper row as a launchable config."""

    id: str
    table: int
    label: str
    paper_avg_len: float
    config: RunConfig


# (table, env, input, n, m, ω, paper average episode length, label)
PAPER_ROWS: list[tuple[int, str, str, int | None, int | None, float | None, float, str]] = [
    (2, "reach", "gt", None, None, None, 3.10, "ground truth s̄"),
    (2, "reach", "perceived", 6, 6, 1.0, 12.42, "perceived, n=6 m=6 ω=1"),
    (2, "reach", "perceived", 6, 6, 0.5, 17.06, "perceived, n=6 m=6 ω=0.5"),
    (2, "reach", "perceived", 6, 0, 0.0, 30.94, "perceived (unconditioned), n=6"),
    (3, "reach_obstacle", "gt", None, None, None, 8.45, "ground truth s̄"),
    (3, "reach_obstacle", "gt+perceived", 6, 0, 0.0, 5.44, "ground truth s̄ + perceived, n=6"),
    (3, "reach_obstacle", "perceived", 16, 0, 0.0, 37.04, "perceived (unconditioned), n=16"),
    (3, "reach_obstacle", "perceived", 6, 6, 1.0, 28.55, "perceived, n=6 m=6 ω=1"),
    (3, "reach_obstacle", "perceived", 8, 6, 1.0, 20.83, "perceived, n=8 m=6 ω=1"),
]


def row_key(env: str, input: str, n: int | None, m: int | None, omega: float | None) -> RowKey:
    """The comparison key; perception fields are dropped for ground-truth input."""
    if input == "gt":
        return (env, input, None, None, None)
    return (env, input, n, m, None if omega is None else round(float(omega), 6))


PAPER: dict[RowKey, tuple[int, float]] = {
    row_key(env, inp, n, m, w): (table, value) for table, env, inp, n, m, w, value, _ in PAPER_ROWS
}


def presets() -> list[Preset]:
    """Every paper row as a RunConfig with the default budget (group ``table<N>``)."""
    out: list[Preset] = []
    for i, (table, env, inp, n, m, w, value, label) in enumerate(PAPER_ROWS):
        tree: dict[str, Any] = {
            "name": f"t{table}-{env}-{inp}" + ("" if n is None else f"-n{n}m{m}w{w}"),
            "group": f"table{table}",
            "input": inp,
            "env": {"name": env},
        }
        if n is not None:
            tree["perception"] = {"n": n, "m": m, "omega": w}
        out.append(
            Preset(
                id=f"table{table}-row{i + 1}",
                table=table,
                label=f"Table {table}: {env}, {label}",
                paper_avg_len=value,
                config=RunConfig.model_validate(tree),
            )
        )
    return out


def table_presets(name: str) -> list[Preset]:
    """The rows of ``table2`` or ``table3``."""
    tables = {"table2": 2, "table3": 3}
    if name not in tables:
        raise ValueError(f"preset {name!r}: unknown; use one of {', '.join(tables)}")
    return [p for p in presets() if p.table == tables[name]]
