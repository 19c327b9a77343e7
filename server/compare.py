"""The comparison table: finished runs grouped by (env, RL input, n, m, ω), aggregated over seeds.

Asked for several groups at once, the key is (group, env, RL input, n, m, ω): the same setting in
two groups stays two rows, each tagged with its ``group`` (groups in the order asked). Asked for one
group, every row carries that group; asked for ids or everything, rows span groups (``group`` null).

Each row holds mean, std and count of every final metric (the dict ``april.pipeline.run``
returned), plus the paper's number where the row is one of the paper's
(:data:`server.presets.PAPER`). The std is the sample standard deviation (ddof=1) over seeds, 0 for
a single seed.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from typing import Any

from pydantic import BaseModel
from sqlmodel import Session, col, select

from april.metrics import FINAL_LEN, FINAL_SUCCESS
from server.models import Run, RunStatus
from server.presets import PAPER, RowKey, row_key


class Stat(BaseModel):
    """Mean, sample std and count of one metric over a row's runs."""

    mean: float
    std: float
    count: int


class CompareRow(BaseModel):
    """One (env, input, n, m, ω) setting (of one group): its runs, seeds and aggregated final metrics."""

    group: str | None = None
    env: str
    input: str
    n: int | None
    m: int | None
    omega: float | None
    runs: list[int]
    seeds: list[int]
    metrics: dict[str, Stat]
    paper_table: int | None
    paper_avg_len: float | None


class CompareTable(BaseModel):
    """Rows in paper order first, then the rest by key."""

    rows: list[CompareRow]
    metrics: list[str]


def _stat(values: list[float]) -> Stat:
    n = len(values)
    mean = sum(values) / n
    std = math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1)) if n > 1 else 0.0
    return Stat(mean=mean, std=std, count=n)


def compare(
    session: Session, *, groups: Sequence[str] = (), ids: Sequence[int] = (), group: str | None = None
) -> CompareTable:
    """Aggregate the succeeded runs of ``groups`` (or the given ids; all if neither); module doc."""
    wanted = list(dict.fromkeys([*groups, *([group] if group is not None else [])]))
    q = select(Run).where(Run.status == RunStatus.succeeded)
    if wanted:
        q = q.where(col(Run.group).in_(wanted))
    if ids:
        q = q.where(col(Run.id).in_(list(ids)))
    grouped: dict[tuple[str | None, RowKey], list[Run]] = {}
    for run in session.exec(q.order_by(col(Run.id))):
        tag = run.group if wanted else None
        grouped.setdefault((tag, row_key(run.env, run.input, run.n, run.m, run.omega)), []).append(run)
    paper_order = {k: i for i, k in enumerate(PAPER)}
    group_order = {g: i for i, g in enumerate(wanted)}
    keys = sorted(
        grouped,
        key=lambda gk: (
            group_order.get(gk[0], 0),
            paper_order.get(gk[1], len(paper_order)),
            json.dumps(gk[1]),
        ),
    )
    rows: list[CompareRow] = []
    names: set[str] = set()
    for tag, key in keys:
        runs = grouped[(tag, key)]
        finals = [json.loads(r.final) if r.final else {} for r in runs]
        metric_names = sorted({k for f in finals for k in f})
        names.update(metric_names)
        values = {k: [float(f[k]) for f in finals if f.get(k) is not None] for k in metric_names}
        stats = {k: _stat(v) for k, v in values.items() if v}  # null (non-finite) finals are skipped
        table, paper = PAPER.get(key, (None, None))
        env, inp, n, m, w = key
        rows.append(
            CompareRow(
                group=tag, env=env, input=inp, n=n, m=m, omega=w,
                runs=[int(r.id or 0) for r in runs], seeds=sorted(r.seed for r in runs),
                metrics=stats, paper_table=table, paper_avg_len=paper,
            )
        )  # fmt: skip
    first = [k for k in (FINAL_LEN, FINAL_SUCCESS) if k in names]
    return CompareTable(rows=rows, metrics=first + sorted(names - set(first)))


def to_csv(table: CompareTable) -> str:
    """The same table as CSV (``group`` first): one column per metric's mean, std and count."""
    out = io.StringIO()
    w = csv.writer(out)
    head = ["group", "env", "input", "n", "m", "omega", "runs", "seeds", "paper_table", "paper_avg_len"]
    for k in table.metrics:
        head += [f"{k}_mean", f"{k}_std", f"{k}_count"]
    w.writerow(head)
    for r in table.rows:
        line: list[Any] = [r.group, r.env, r.input, r.n, r.m, r.omega, " ".join(map(str, r.runs)),
                           " ".join(map(str, r.seeds)), r.paper_table, r.paper_avg_len]  # fmt: skip
        for k in table.metrics:
            s = r.metrics.get(k)
            line += [s.mean, s.std, s.count] if s else ["", "", 0]
        w.writerow(["" if v is None else v for v in line])
    return out.getvalue()
