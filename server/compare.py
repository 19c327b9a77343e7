"""The comparison table: finished runs grouped by (env, RL input, n, m, ω), aggregated over seeds.

Asked for several groups at once, the key is (group, env, RL input, n, m, ω): the same setting in
two groups stays two rows, each tagged with its ``group`` (groups in the order asked). Asked for one
group, every row carries that group; asked for ids or everything, rows span groups (``group`` null).

Each row holds mean, std and count of every final metric (the dict ``april.pipeline.run``
returned), plus the paper's number where the row is one of the paper's
(:data:`server.presets.PAPER`). The figures come from :mod:`april.stats`, as ``april reproduce``'s
tables do, so the same runs read the same on the page, in the CSV and in ``results/``: the std is the
sample standard deviation (ddof = 1) over seeds, **null with one seed** (no spread measured); the
average episode length and the success rate also carry a 95% bootstrap interval (``ci_low``,
``ci_high``; null with one seed). For the episode length it resamples seeds × test episodes when
every run of the row has the same final-evaluation episodes stored (phase ``eval``, their mean the
run's figure), else the seeds' figures; ``ci_episodes`` says which (E, or null).

:func:`sensitivity` reads one sweep group the other way: a final metric against ω (one line per
(env, input, n, m)) or against n − m (one line per ω), each point the same :mod:`april.stats`
summary of its seeds.
"""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Sequence
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from april import stats
from april.metrics import FINAL_LEN, FINAL_SUCCESS
from server.models import RunStatus
from server.presets import PAPER, RowKey, row_key
from server.store import crud
from server.store.crud import CompareInputs, CompareRun

# every field is in every answer, defaults included: the schema says so (web/src/api_types.ts)
ANSWER = ConfigDict(json_schema_serialization_defaults_required=True)


class Stat(BaseModel):
    """Mean, sample std (ddof = 1; null with one run) and count of one metric over a row's runs, and
    for the headline metrics a 95% bootstrap interval (null with one run; module doc)."""

    model_config = ANSWER

    mean: float
    std: float | None
    count: int
    ci_low: float | None = None
    ci_high: float | None = None
    ci_episodes: int | None = None


class CompareRow(BaseModel):
    """One (env, input, n, m, ω) setting (of one group): its runs, seeds and aggregated final metrics."""

    model_config = ANSWER

    group: str | None = None
    env: str
    input: str
    n: int | None
    m: int | None
    omega: float | None
    runs: list[int]
    run_names: list[str] = Field(description="The runs' names, in the order of `runs`.")
    seeds: list[int]
    metrics: dict[str, Stat]
    paper_table: int | None
    paper_avg_len: float | None


class CompareClaim(BaseModel):
    """One ordering of a table's rows ("A < B", shorter episodes) judged by ``april reproduce``'s claim
    rule on the same runs (:func:`april.stats.compare_claim`: a paired t-interval over seeds; under
    5 seeds ``too few seeds``), so the page reads the verdicts of the results files."""

    model_config = ANSWER

    group: str | None
    claim: str
    diff: float
    ci_low: float | None
    ci_high: float | None
    method: str
    verdict: str
    seeds: int
    p_improve: float


class CompareTable(BaseModel):
    """Rows in paper order first, then the rest by key; ``claims``: those of a table's group (a
    paper table, an ``april reproduce`` table or an atlas) whose two rows ran on the same seeds."""

    rows: list[CompareRow]
    metrics: list[str]
    claims: list[CompareClaim] = []


INTERVAL_METRICS = (FINAL_LEN, FINAL_SUCCESS)  # the others: mean, std and count only


def _stat(values: list[float], episodes: list[list[float]] | None = None, interval: bool = False) -> Stat:
    if not interval:
        n = len(values)
        return Stat(mean=sum(values) / n, std=stats.sample_std(values), count=n)
    s = stats.summarise(values, episodes)
    return Stat(
        mean=s.mean, std=s.std, count=s.seeds, ci_low=s.ci_low, ci_high=s.ci_high, ci_episodes=s.episodes
    )


def _episode_matrix(
    runs: list[CompareRun], finals: list[dict[str, Any]], lengths: dict[int, dict[int, float]]
) -> list[list[float]] | None:
    """The runs' test episodes (seed order) when every run has the same ones and they make its figure."""
    rows, indices = [], None
    for run, final in zip(runs, finals, strict=True):
        eps = lengths.get(run.id, {})
        if not eps or final.get(FINAL_LEN) is None or (indices is not None and set(eps) != indices):
            return None
        indices = set(eps)
        row = [eps[i] for i in sorted(eps)]
        if abs(sum(row) / len(row) - float(final[FINAL_LEN])) > 1e-9:
            return None  # not the episodes behind the run's figure (e.g. a partly stored evaluation)
        rows.append(row)
    return rows


def compare(
    db: Any, *, groups: Sequence[str] = (), ids: Sequence[int] = (), group: str | None = None
) -> CompareTable:
    """Aggregate the succeeded runs of ``groups`` (or the given ids; all if neither); module doc.
    ``db``: a store session or connection."""
    wanted = [*groups, *([group] if group is not None else [])]
    return compare_table(crud.compare_inputs(db, groups=wanted, ids=ids))


def compare_table(inputs: CompareInputs) -> CompareTable:
    """The table of :func:`compare`, a pure function of its inputs (:class:`~server.store.crud.CompareInputs`,
    which are also its cache key: :mod:`server.compare_cache`)."""
    wanted = list(inputs.groups)
    grouped: dict[tuple[str | None, RowKey], list[CompareRun]] = {}
    for run in inputs.runs:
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
    row_episodes: list[list[list[float]] | None] = []  # each row's S × E test episodes (claims)
    row_values: list[list[float]] = []  # each row's avg_len per run, in seed order (claims)
    names: set[str] = set()
    lengths = inputs.lengths()
    for tag, key in keys:
        # seed order (then id): the order april reproduce resamples a row's seeds in
        runs = sorted(grouped[(tag, key)], key=lambda r: (r.seed, r.id))
        by_id = sorted(runs, key=lambda r: r.id)
        finals = [json.loads(r.final) if r.final else {} for r in runs]
        metric_names = sorted({k for f in finals for k in f})
        names.update(metric_names)
        values = {k: [float(f[k]) for f in finals if f.get(k) is not None] for k in metric_names}
        episodes = _episode_matrix(runs, finals, lengths)
        row_episodes.append(episodes)
        figures = {
            k: _stat(v, episodes if k == FINAL_LEN else None, k in INTERVAL_METRICS)
            for k, v in values.items()
            if v
        }  # null (non-finite) finals are skipped
        table, paper = PAPER.get(key, (None, None))
        env, inp, n, m, w = key
        rows.append(
            CompareRow(
                group=tag, env=env, input=inp, n=n, m=m, omega=w,
                runs=[r.id for r in by_id], run_names=[r.name for r in by_id],
                seeds=sorted(r.seed for r in runs),
                metrics=figures, paper_table=table, paper_avg_len=paper,
            )
        )  # fmt: skip
        row_values.append(values.get(FINAL_LEN, []))
    first = [k for k in (FINAL_LEN, FINAL_SUCCESS) if k in names]
    judged = _claims(rows, row_values, row_episodes)
    return CompareTable(rows=rows, metrics=first + sorted(names - set(first)), claims=judged)


# --- claims (issue 34): the results files' rule, on the rows of a table's group ------------------
_TABLE_GROUP = re.compile(r"^(?:reproduce-)?table([23])(?:-.*)?$")


def table_of_group(group: str | None) -> int | None:
    """The table whose claims a group's rows are judged by: ``table2`` (a preset), ``reproduce-table3``
    (…``-quick``, ``-<tag>``), ``atlas-reach`` (an atlas table); None for any other group."""
    from april.reproduce import atlas

    if group is None:
        return None
    hit = _TABLE_GROUP.match(group)
    if hit:
        return int(hit.group(1))
    return next(
        (t for t in (*atlas.FULL, *atlas.SMOKE) for q in (False, True) if atlas.group(t, q) == group), None
    )


def _claims(
    rows: list[CompareRow], values: list[list[float]], episodes: list[list[list[float]] | None]
) -> list[CompareClaim]:
    """Each table group's claims by :func:`april.reproduce.report.claims` (the results files' code)
    over its rows with one run a seed; a row whose runs repeat a seed (two budgets of one setting)
    or that ran on other seeds than its pair is left out, and so is its claim."""
    from april.reproduce.report import EPISODES, claims
    from april.reproduce.rows import Row, table_rows

    out: list[CompareClaim] = []
    for tag in dict.fromkeys(r.group for r in rows):
        table = table_of_group(tag)
        if table is None:
            continue
        mine = [
            (r, v, e) for r, v, e in zip(rows, values, episodes, strict=True)
            if r.group == tag and len(v) == len(r.seeds) == len(set(r.seeds)) > 0
        ]  # fmt: skip
        if not mine:
            continue
        common = max(
            (tuple(r.seeds) for r, _, _ in mine), key=lambda s: sum(tuple(r.seeds) == s for r, _, _ in mine)
        )
        # a row's budget as its table defines it (the atlas's (6,6) at the latent budget)
        budgets: dict[tuple[Any, ...], list[str]] = {}
        for t_row in table_rows(table):
            budgets.setdefault((t_row.input, t_row.n, t_row.m, t_row.omega), []).append(t_row.budget_name)
        report_rows = []
        for r, v, eps in mine:
            own = budgets.get((r.input, r.n, r.m, r.omega), [])
            if tuple(r.seeds) != common or len(own) > 1:
                continue
            report_rows.append({
                "input": r.input, "n": r.n, "m": r.m, "omega": r.omega,
                "budget": own[0] if own else Row(0, "", r.input, r.n, r.m, r.omega, 0.0).budget_name,
                "seeds": len(r.seeds), "mean_len": r.metrics[FINAL_LEN].mean,
                "paper": r.paper_avg_len if r.paper_avg_len is not None else float("nan"),
                "per_seed": " ".join(repr(x) for x in v), EPISODES: eps or [],
            })  # fmt: skip
        for c in claims(table, report_rows):
            out.append(
                CompareClaim(group=tag, **{k: c[k] for k in CompareClaim.model_fields if k != "group"})
            )
    return out


def to_csv(table: CompareTable) -> str:
    """The same table as CSV (``group`` first; ``run_count`` as the page's column, ``run_ids`` the runs
    themselves, space-separated): per metric its mean, std (blank with one run), count
    and 95% interval (``_ci_low``, ``_ci_high``: blank where none was measured)."""
    out = io.StringIO()
    w = csv.writer(out)
    head = [
        "group",
        "env",
        "input",
        "n",
        "m",
        "omega",
        "run_count",
        "run_ids",
        "seeds",
        "paper_table",
        "paper_avg_len",
    ]
    for k in table.metrics:
        head += [f"{k}_mean", f"{k}_std", f"{k}_count", f"{k}_ci_low", f"{k}_ci_high"]
    w.writerow(head)
    for r in table.rows:
        line: list[Any] = [r.group, r.env, r.input, r.n, r.m, r.omega, len(r.runs), " ".join(map(str, r.runs)),
                           " ".join(map(str, r.seeds)), r.paper_table, r.paper_avg_len]  # fmt: skip
        for k in table.metrics:
            s = r.metrics.get(k)
            line += [s.mean, s.std, s.count, s.ci_low, s.ci_high] if s else ["", "", 0, "", ""]
        w.writerow(["" if v is None else v for v in line])
    return out.getvalue()


# --- the sensitivity view: one final metric of a sweep against ω (a line per (n, m)) or n − m ---------
SensitivityX = Literal["omega", "n_minus_m"]
X_LABELS: dict[str, str] = {
    "omega": "ω (weight of the conditioning loss)",
    "n_minus_m": "n − m (free latent dims)",
}


class UnknownGroup(LookupError):
    """The group has no runs at all."""


class UnknownMetric(ValueError):
    """The metric is no final metric of the group's finished runs (``known`` lists those that are)."""

    def __init__(self, message: str, known: list[str]) -> None:
        super().__init__(message)
        self.known = known


class SensitivityPoint(BaseModel):
    """One x of one line: the metric over its runs (seeds), as :func:`april.stats.summarise` gives it
    (mean; sample std and 95% bootstrap interval, null with one seed)."""

    x: float
    mean: float
    std: float | None
    ci_low: float | None
    ci_high: float | None
    count: int = Field(description="Runs (seeds) behind the point.")
    ci_episodes: int | None = Field(
        description="Test episodes per seed resampled for the interval; null: seeds only."
    )
    run_ids: list[int]
    run_names: list[str]
    seeds: list[int]


class SensitivityLine(BaseModel):
    """The runs sharing everything but x: env and input, and (n, m) for x = ω, or ω for x = n − m."""

    label: str
    env: str
    input: str
    n: int | None
    m: int | None
    omega: float | None
    points: list[SensitivityPoint]


class Sensitivity(BaseModel):
    """A sweep group's final ``metric`` against ``x``, per line; ``runs`` succeeded runs used,
    ``skipped`` succeeded runs without the fields x needs (e.g. ``input=gt``: no n, m, ω), ``pending``
    runs not finished yet (queued, running, interrupted), ``failed`` failed or cancelled ones."""

    group: str
    metric: str
    x: SensitivityX
    x_label: str
    lines: list[SensitivityLine]
    runs: int
    skipped: int
    pending: int
    failed: int


def sensitivity(db: Any, *, group: str, metric: str, x: SensitivityX) -> Sensitivity:
    """The sensitivity of ``metric`` to ``x`` over the succeeded runs of ``group`` (class docs).

    Raises :class:`UnknownGroup` for a group without runs and :class:`UnknownMetric` for a metric no
    finished run of the group reported (with the ones it did)."""
    runs = crud.group_runs(db, group=group)
    if not runs:
        raise UnknownGroup(f"group {group!r} has no runs")
    done = [r for r in runs if r.status == RunStatus.succeeded]
    finals = {r.id: json.loads(r.final) if r.final else {} for r in done}
    known = sorted({k for f in finals.values() for k, v in f.items() if v is not None})
    if done and metric not in known:
        raise UnknownMetric(
            f"{metric[:100]!r} is no final metric of group {group!r}'s finished runs; one of: {', '.join(known)}",
            known,
        )
    lines: dict[tuple[Any, ...], dict[float, list[CompareRun]]] = {}
    skipped = 0
    for r in done:
        if r.n is None or r.m is None or r.omega is None or finals[r.id].get(metric) is None:
            skipped += 1
            continue
        line = (r.env, r.input, r.n, r.m, None) if x == "omega" else (r.env, r.input, None, None, r.omega)
        at = float(r.omega) if x == "omega" else float(r.n - r.m)
        lines.setdefault(line, {}).setdefault(at, []).append(r)
    lengths = crud.eval_lengths(db, run_ids=[r.id for r in done]) if metric == FINAL_LEN else {}
    out: list[SensitivityLine] = []
    for (env, inp, n, m, w), points in sorted(lines.items(), key=lambda kv: json.dumps(kv[0])):
        pts: list[SensitivityPoint] = []
        for at in sorted(points):
            group_runs = sorted(points[at], key=lambda r: (r.seed, r.id))  # seed order, as compare
            fs = [finals[r.id] for r in group_runs]
            values = [float(f[metric]) for f in fs]
            episodes = _episode_matrix(group_runs, fs, lengths) if metric == FINAL_LEN else None
            s = stats.summarise(values, episodes)
            pts.append(
                SensitivityPoint(
                    x=at, mean=s.mean, std=s.std, ci_low=s.ci_low, ci_high=s.ci_high, count=s.seeds,
                    ci_episodes=s.episodes, run_ids=[r.id for r in group_runs],
                    run_names=[r.name for r in group_runs], seeds=[r.seed for r in group_runs],
                )
            )  # fmt: skip
        label = f"{env} {inp} " + (f"n={n} m={m}" if x == "omega" else f"ω={w:g}")
        out.append(SensitivityLine(label=label, env=env, input=inp, n=n, m=m, omega=w, points=pts))
    statuses = [r.status for r in runs]
    return Sensitivity(
        group=group, metric=metric, x=x, x_label=X_LABELS[x], lines=out, runs=len(done) - skipped,
        skipped=skipped, pending=sum(s in (RunStatus.queued, RunStatus.running, RunStatus.interrupted) for s in statuses),
        failed=sum(s in (RunStatus.failed, RunStatus.cancelled) for s in statuses),
    )  # fmt: skip
