"""How long a run will take, from the runs of the same kind this server has finished (issue 20).

``estimate(session, cfg)`` looks at earlier succeeded runs (not ``april reproduce``'s: a derived row
re-uses its base run's policy, so its wall time is not a run's) and answers the median of their wall
times (``final/wall_s``, else finished − started) and of their seconds per phase (from the progress
events the server logged: explore, fit_gp, fit_perception, rl, evaluate), with the basis:

1. the same kind: the same config apart from ``IGNORED`` (name, group, seed, device, threads);
2. else the same env, input and budget: the fields any recipe of :mod:`april.recipes` sets
   (``BUDGET_KEYS``), so a quick run is estimated from quick runs;
3. else none: "no earlier run of this kind".

One small read query per call over the newest ``SCAN`` succeeded runs of the env and input, plus
their progress events, both in the store (:func:`server.store.crud.finished_runs_like`,
:func:`server.store.crud.progress_events`).
"""

from __future__ import annotations

import json
import statistics
from typing import Any

from pydantic import BaseModel, ValidationError

from april.config import RunConfig
from april.metrics import FINAL_WALL_S, LOOP_PHASES, PHASE_DONE
from april.recipes import RECIPES
from server.models import Run
from server.store import crud

IGNORED = ("name", "group", "seed", "device", "threads")
BUDGET_KEYS = tuple(
    sorted({k for r in RECIPES.values() for k in r if k not in ("name", "input")} | {"explore.episodes"})
)
SCAN = 200  # newest succeeded runs of the env and input looked at
USE = 10  # newest matching runs the median is taken over
PHASES = ("explore", "fit_gp", "fit_perception", "rl", "evaluate")  # april bench speed's names


class Estimate(BaseModel):
    """The expected seconds of a run (null with no earlier run to go by), per phase, and the basis."""

    seconds: float | None
    phases: dict[str, float] = {}
    runs: int
    run_ids: list[int] = []
    match: str  # "same" | "budget" | "none"
    basis: str


def _flat(tree: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def kind_key(cfg: RunConfig) -> str:
    """The config without the fields that do not change what a run costs."""
    flat = _flat(cfg.model_dump(mode="json"))
    return json.dumps({k: v for k, v in flat.items() if k not in IGNORED}, sort_keys=True)


def budget_key(cfg: RunConfig) -> str:
    flat = _flat(cfg.model_dump(mode="json"))
    return json.dumps([str(cfg.env.name), str(cfg.input), *(flat.get(k) for k in BUDGET_KEYS)])


def _wall(run: Run) -> float | None:
    final = json.loads(run.final) if run.final else {}
    wall = final.get(FINAL_WALL_S)
    if isinstance(wall, int | float) and wall > 0:
        return float(wall)
    if run.started_at and run.finished_at:
        return max((run.finished_at - run.started_at).total_seconds(), 0.0)
    return None


def phase_seconds(db: Any, run_ids: list[int]) -> dict[int, dict[str, float]]:
    """Seconds per phase of each run, from the times of its progress events (a phase lasts from its
    first event to the next phase's; imagine, relabel and update are ``rl``)."""
    rows = crud.progress_events(db, run_ids=run_ids)
    by_run: dict[int, list[tuple[str, float]]] = {}
    for run_id, data, t in rows:
        phase = str(json.loads(data).get("phase", ""))
        by_run.setdefault(int(run_id or 0), []).append(("rl" if phase in LOOP_PHASES else phase, float(t)))
    out: dict[int, dict[str, float]] = {}
    for run_id, seq in by_run.items():
        secs: dict[str, float] = {}
        current, since = seq[0]
        for phase, t in seq[1:]:
            if phase != current:
                secs[current] = secs.get(current, 0.0) + max(t - since, 0.0)
                current, since = phase, t
        secs.pop(PHASE_DONE, None)
        if current == PHASE_DONE:  # a complete record only
            out[run_id] = {p: round(secs.get(p, 0.0), 3) for p in PHASES}
    return out


def _plural(n: int) -> str:
    return f"{n} earlier run{'' if n == 1 else 's'}"


def estimate(db: Any, cfg: RunConfig) -> Estimate:
    """The median wall time (and phase seconds) of the newest finished runs like ``cfg``."""
    candidates = crud.finished_runs_like(db, env=str(cfg.env.name), input=str(cfg.input), limit=SCAN)
    want_kind, want_budget = kind_key(cfg), budget_key(cfg)
    same: list[tuple[Run, float]] = []
    similar: list[tuple[Run, float]] = []
    for run in candidates:
        wall = _wall(run)
        if wall is None:
            continue
        try:
            other = RunConfig.model_validate_json(run.config)
        except ValidationError:  # stored by an older version that no longer validates
            continue
        if kind_key(other) == want_kind:
            same.append((run, wall))
        elif budget_key(other) == want_budget:
            similar.append((run, wall))
    if same:
        chosen, match, what = same[:USE], "same", "of this kind"
    elif similar:
        chosen, match, what = similar[:USE], "budget", "with the same env, input and budget"
    else:
        return Estimate(seconds=None, runs=0, match="none", basis="no earlier run of this kind")
    ids = [r.id or 0 for r, _ in chosen]
    seconds = statistics.median(w for _, w in chosen)
    per_run = phase_seconds(db, ids)
    phases = (
        {p: round(statistics.median(s[p] for s in per_run.values()), 3) for p in PHASES} if per_run else {}
    )
    n = len(chosen)
    basis = f"{'median of ' if n > 1 else ''}{_plural(n)} {what}"
    return Estimate(seconds=round(seconds, 3), phases=phases, runs=n, run_ids=ids, match=match, basis=basis)
