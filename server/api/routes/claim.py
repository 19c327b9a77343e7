"""An ordering claim between two sets of runs: "A < B" on a final metric, judged by april.stats.

``GET /api/compare/claim?a=3,4&b=5,6`` pairs the runs of A and B by seed (seed s of A against seed s
of B: they share their exploration data and test resets) and answers :func:`april.stats.compare_claim`'s
judgement, the one ``april reproduce`` prints under its tables: the mean paired difference A − B
(each seed's difference the mean over its test episodes where every run stored the same ones), the
paired t-interval over the seeds (the seed is the unit of replication), P(A better) and the verdict
(``holds``: the interval lies below 0; ``reversed``: above; ``not resolved``: it spans 0; ``too few
seeds``: under 5 seeds, whatever the interval). Lower is better here, as
for the average episode length; for a metric where higher is better, read ``reversed`` as A ahead.

The client (:mod:`april_client`) and its notebook read their verdicts from here, so a verdict is
computed in one place, on the server, next to the Compare table's intervals.
"""

from __future__ import annotations

import json
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel, Field, StringConstraints

from april import stats
from april.metrics import FINAL_LEN
from server.api.deps import INT64_MAX, FieldError, SessionDep
from server.compare import _episode_matrix
from server.models import Run, RunStatus
from server.store import crud

router = APIRouter(prefix="/compare", tags=["compare"])
# run ids as the schema says them, so a schema-valid query is one the route takes (digits, commas)
RunIds = Annotated[str, StringConstraints(pattern=r"^[1-9][0-9]{0,17}(,[1-9][0-9]{0,17})*$", max_length=4000)]


class ClaimSide(BaseModel):
    """One side of a claim: its runs in seed order, their seeds and per-seed figures, and the mean."""

    runs: list[int]
    seeds: list[int]
    values: list[float] = Field(description="Each run's final figure of the metric, in seed order.")
    mean: float


class ClaimPublic(BaseModel):
    """ "A < B" judged on the paired difference A − B (:class:`april.stats.Claim`)."""

    claim: str
    metric: str
    a: ClaimSide
    b: ClaimSide
    diff: float = Field(description="Mean of A − B over the paired seeds (and test episodes).")
    ci_low: float | None = Field(description="95% interval of the difference over seeds; null with one seed.")
    ci_high: float | None
    method: str = Field(description="How the interval is made (april.stats.CLAIM_METHOD).")
    episodes: int | None = Field(description="Test episodes a seed's difference averages; null: its finals.")
    p_improve: float = Field(description="P(A_s < B_t) over all pairs of seeds, ties ½.")
    verdict: str = Field(description=f"One of: {', '.join(stats.VERDICTS)}.")
    seeds: int


def _ids(field: str, items: list[str]) -> list[int]:
    try:
        ids = [int(i) for item in items for i in item.split(",") if i.strip()]
    except ValueError:
        raise FieldError(field, f"{','.join(items)[:100]!r}: expected run ids, e.g. {field}=3,4") from None
    if not ids:
        raise FieldError(field, "give at least one run id")
    if any(not 1 <= i <= INT64_MAX for i in ids):
        raise FieldError(field, f"run ids lie between 1 and {INT64_MAX}")
    return list(dict.fromkeys(ids))


def _side(session: SessionDep, field: str, ids: list[int], metric: str) -> tuple[list[Run], list[float]]:
    runs = []
    for run_id in ids:
        run = crud.get_run(session, run_id=run_id)
        if run is None:
            raise HTTPException(404, detail=f"run {run_id} not found")
        if run.status != RunStatus.succeeded:
            raise FieldError(field, f"run {run_id} is {run.status}; only succeeded runs are judged")
        runs.append(run)
    runs.sort(key=lambda r: (r.seed, r.id or 0))
    seeds = [r.seed for r in runs]
    if len(set(seeds)) != len(seeds):
        raise FieldError(field, f"two runs share a seed ({seeds}); each side pairs one run per seed")
    values = []
    for r in runs:
        final = json.loads(r.final) if r.final else {}
        if final.get(metric) is None:
            known = ", ".join(sorted(k for k, v in final.items() if v is not None)) or "none"
            raise FieldError("metric", f"run {r.id} reported no final {metric[:100]!r} (it has: {known})")
        values.append(float(final[metric]))
    return runs, values


@router.get("/claim")
def read_claim(
    session: SessionDep,
    a: Annotated[
        list[RunIds], Query(min_length=1, description="Runs of A (repeat or comma-separate), one per seed.")
    ],
    b: Annotated[list[RunIds], Query(min_length=1, description="Runs of B, on the same seeds as A.")],
    metric: Annotated[
        str, Query(min_length=1, max_length=200, description="A final metric key (lower is better).")
    ] = FINAL_LEN,
    label_a: Annotated[str, Query(max_length=200, description="A's name in the claim's text.")] = "A",
    label_b: Annotated[str, Query(max_length=200, description="B's name in the claim's text.")] = "B",
) -> ClaimPublic:
    """Judge "A < B" on ``metric`` from runs paired by seed (module doc)."""
    runs_a, va = _side(session, "a", _ids("a", a), metric)
    runs_b, vb = _side(session, "b", _ids("b", b), metric)
    if [r.seed for r in runs_a] != [r.seed for r in runs_b]:
        raise FieldError(
            "b",
            f"A's seeds {[r.seed for r in runs_a]} and B's {[r.seed for r in runs_b]} differ; pair them by seed",
        )
    ea = eb = None
    if metric == FINAL_LEN:  # per test episode where both sides stored the same evaluation episodes
        lengths = crud.eval_lengths(session, run_ids=[int(r.id or 0) for r in runs_a + runs_b])
        ea = _episode_matrix(runs_a, [{FINAL_LEN: v} for v in va], lengths)
        eb = _episode_matrix(runs_b, [{FINAL_LEN: v} for v in vb], lengths)
    c = stats.compare_claim(f"{label_a} < {label_b}", va, vb, ea, eb)
    paired = ea is not None and eb is not None and len(ea[0]) == len(eb[0])
    return ClaimPublic(
        claim=c.claim, metric=metric, diff=c.diff, ci_low=c.ci_low, ci_high=c.ci_high,
        method=c.method, episodes=len(ea[0]) if paired and ea else None,
        p_improve=c.p_improve, verdict=c.verdict, seeds=c.seeds,
        a=ClaimSide(runs=[int(r.id or 0) for r in runs_a], seeds=[r.seed for r in runs_a], values=va,
                    mean=sum(va) / len(va)),
        b=ClaimSide(runs=[int(r.id or 0) for r in runs_b], seeds=[r.seed for r in runs_b], values=vb,
                    mean=sum(vb) / len(vb)),
    )  # fmt: skip
