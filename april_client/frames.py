"""The server's answers as pandas frames: runs (one row a run), a run's metrics (long), its episodes,
the Compare table. Typed: ids and counts int64 (``Int64`` where the server may answer null: n, m),
figures float64 (NaN for null), times ``datetime64[us, UTC]``, text ``str``.

Only arranging: every figure comes from the server as it answered (nothing recomputed here).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from typing import Any

import pandas as pd

from april.metrics import CATALOGUE, FINAL_LEN, FINAL_SUCCESS
from server.compare import CompareTable
from server.models import EpisodePublic, MetricsPublic, RunPublic

# The Runs page's columns, in its order (web/src/pages/runs.ts COLUMNS): its "name / group" cell is
# two columns here, "avg ep. length" and "success" the two headline finals, "started" and "duration".
PAGE_COLUMNS = ["id", "name", "group", "env", "input", "n", "m", "omega", "seed", "status", "progress",
                FINAL_LEN, FINAL_SUCCESS, "started_at", "duration_s"]  # fmt: skip
# The rest of a run's record, after the other final metrics and before its config.
MORE_COLUMNS = ["phase", "message", "error", "created_at", "finished_at", "attempts", "executor", "worker",
                "cancel_requested"]  # fmt: skip
TIME_COLUMNS = ("started_at", "created_at", "finished_at")
FINAL_ORDER = [m.key for m in CATALOGUE if m.final]  # the catalogue's order for the other finals

DTYPES: dict[str, Any] = {
    "id": "int64", "name": "str", "group": "str", "env": "str", "input": "str", "n": "Int64", "m": "Int64",
    "omega": "float64", "seed": "int64", "status": "str", "progress": "float64", "duration_s": "float64",
    "phase": "str", "message": "str", "error": "str", "attempts": "int64", "executor": "str", "worker": "str",
    "cancel_requested": "bool",
}  # fmt: skip


def flatten(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"perception": {"n": 6}}`` → ``{"perception.n": 6}``; lists stay values."""
    out: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out


def _utc(values: Iterable[Any]) -> pd.Series:
    return pd.Series(pd.to_datetime(list(values), utc=True, format="ISO8601")).astype("datetime64[us, UTC]")


def runs_frame(runs: Sequence[RunPublic]) -> pd.DataFrame:
    """One row a run: the Runs page's columns, the other final metrics, the rest of the record, then the
    config flattened (``perception.n``, ``a2c.lr``, …; the top-level ``name``, ``group``, ``seed``,
    ``input`` are the run's own columns already). ``duration_s``: finished − started (NaN until then)."""
    finals = {k for r in runs for k in (r.final or {})}
    others = [k for k in FINAL_ORDER if k in finals and k not in PAGE_COLUMNS]
    others += sorted(finals - set(others) - set(PAGE_COLUMNS))
    records, configs = [], []
    for r in runs:
        rec = r.model_dump(mode="json", exclude={"final", "config"})
        for k in (FINAL_LEN, FINAL_SUCCESS, *others):
            rec[k] = (r.final or {}).get(k)
        rec["duration_s"] = (
            (r.finished_at - r.started_at).total_seconds() if r.started_at and r.finished_at else None
        )
        records.append(rec)
        configs.append(flatten(r.config or {}))
    columns = PAGE_COLUMNS + others + MORE_COLUMNS
    frame = pd.DataFrame.from_records(records, columns=columns)
    for col in columns:
        if col in TIME_COLUMNS:
            frame[col] = _utc(frame[col])
        elif col in DTYPES:
            frame[col] = frame[col].astype(DTYPES[col])  # str: null → NaN
        else:  # a final metric: null → NaN
            frame[col] = pd.to_numeric(frame[col], errors="coerce").astype("float64")
    cfg = pd.DataFrame.from_records(configs) if configs and any(configs) else pd.DataFrame(index=frame.index)
    cfg = cfg.drop(columns=[c for c in cfg.columns if c in frame.columns])
    return pd.concat([frame, cfg], axis=1)


def metrics_frame(answer: MetricsPublic) -> pd.DataFrame:
    """The long frame of a run's series: ``step`` (int64), ``key`` (str), ``value`` (float64, NaN where
    the core reported NaN or inf), ``time`` (the wall time the point was reported, UTC)."""
    rows = [
        (step, key, value, t)
        for key, s in answer.series.items()
        for step, value, t in zip(s.steps, s.values, s.wall_time, strict=True)
    ]
    frame = pd.DataFrame.from_records(rows, columns=["step", "key", "value", "time"])
    return frame.astype({"step": "int64", "key": "str", "value": "float64"}).assign(
        time=pd.to_datetime(frame["time"].astype("float64"), unit="s", utc=True).astype("datetime64[us, UTC]")
    )


def episodes_frame(episodes: Sequence[EpisodePublic], trajectory: bool = False) -> pd.DataFrame:
    """A run's episodes in report order: id, run_id, phase, index, length, success, frames_path (and
    ``trajectory``, the EpisodeRecord as a dict, when asked for)."""
    cols = ["id", "run_id", "phase", "index", "length", "success", "frames_path"] + (
        ["trajectory"] if trajectory else []
    )
    frame = pd.DataFrame.from_records([e.model_dump(include=set(cols)) for e in episodes], columns=cols)
    return frame.astype({"id": "int64", "run_id": "int64", "phase": "str", "index": "int64", "length": "int64",
                         "success": "bool"})  # fmt: skip


STAT_FIELDS = ("mean", "std", "count", "ci_low", "ci_high", "ci_episodes")


def compare_frame(table: CompareTable) -> pd.DataFrame:
    """The Compare page's table: a row per setting (per group), its runs, seeds, the paper's figure and
    our/paper ratio of the average episode length (the page's own division), then per final metric (the
    table's order) ``<key>_mean``, ``_std``, ``_count``, ``_ci_low``, ``_ci_high``, ``_ci_episodes``, as
    ``GET /api/compare`` answered them (its CSV's column names)."""
    head = ["group", "env", "input", "n", "m", "omega", "runs", "run_names", "seeds", "paper_table",
            "paper_avg_len", "ratio"]  # fmt: skip
    records = []
    for row in table.rows:
        rec: dict[str, Any] = row.model_dump(include=set(head))
        length = row.metrics.get(FINAL_LEN)
        rec["ratio"] = length.mean / row.paper_avg_len if length and row.paper_avg_len else None
        for key in table.metrics:
            stat = row.metrics.get(key)
            for f in STAT_FIELDS:
                rec[f"{key}_{f}"] = getattr(stat, f) if stat is not None else (0 if f == "count" else None)
        records.append(rec)
    columns = head + [f"{k}_{f}" for k in table.metrics for f in STAT_FIELDS]
    frame = pd.DataFrame.from_records(records, columns=columns)
    types: dict[str, Any] = {"env": "str", "input": "str", "n": "Int64", "m": "Int64", "omega": "float64",
                             "paper_table": "Int64", "paper_avg_len": "float64", "ratio": "float64"}  # fmt: skip
    for k in table.metrics:
        types.update({f"{k}_{f}": "float64" for f in ("mean", "std", "ci_low", "ci_high")})
        types.update({f"{k}_count": "int64", f"{k}_ci_episodes": "Int64"})
    frame = frame.astype(types)
    frame["group"] = frame["group"].astype("object").where(frame["group"].notna(), None)
    return frame


def exportable(frame: pd.DataFrame) -> pd.DataFrame:
    """The frame with list-valued cells (``env.camera.lookat``, ``perception.channels``) as JSON text, so
    CSV and parquet hold flat scalar columns that read back as they were written."""
    out = frame.copy()
    for col in out.columns:
        if out[col].dtype == object and out[col].map(lambda v: isinstance(v, list | tuple)).any():
            out[col] = (
                out[col].map(lambda v: json.dumps(v) if isinstance(v, list | tuple) else v).astype("str")
            )
    return out
