"""Sweeps: a grid over config fields (or a paper table over seeds) expanded into runs of one group."""

from __future__ import annotations

import itertools
import time
from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query, Request
from pydantic import ValidationError

from april.config import ConfigError, RunConfig, _set_path, format_error_line
from april.splits import VALIDATION_EPISODES, VALIDATION_SEED
from server.api.deps import EngineDep, FieldError, wake_dispatcher
from server.models import SweepCreate, SweepPublic
from server.presets import table_presets
from server.store import crud
from server.store.db import write_session

router = APIRouter(prefix="/sweeps", tags=["sweeps"])

MAX_SWEEP_RUNS = 1000


def validation_budget(budget: dict[str, Any]) -> dict[str, Any]:
    """A grid sweep's evaluation moved to the validation resets (april.splits), at most their count."""
    return {
        "eval_seed": VALIDATION_SEED,
        "eval_episodes": min(int(budget["eval_episodes"]), VALIDATION_EPISODES),
    }


def expand(sweep: SweepCreate) -> tuple[str, list[RunConfig]]:
    """The group name and the validated configs of a sweep (422 naming the bad point)."""
    group = sweep.group or sweep.base.group or f"sweep-{time.strftime('%Y%m%d-%H%M%S')}"
    trees: list[dict[str, Any]] = []
    if sweep.preset:
        if sweep.split == "validation":
            raise FieldError(
                "split", "a preset is a paper table, made on the test resets: leave split unset or 'test'"
            )
        try:
            rows = table_presets(sweep.preset)
        except ValueError as e:
            raise FieldError("preset", str(e)) from None
        for row in rows:
            for seed in sweep.seeds or [0]:
                tree = row.config.model_dump(mode="json")
                tree.update(seed=seed, name=f"{tree['name']} s{seed}")
                trees.append(tree)
    else:
        if not sweep.grid:
            raise FieldError("grid", "give a grid (e.g. {'perception.omega': [0, 0.5, 1]}) or a preset")
        for path, values in sweep.grid.items():
            if not values:
                raise FieldError(f"grid.{path[:100]}", "needs at least one value")
        total = 1
        for values in sweep.grid.values():
            total *= len(values)
        if total > MAX_SWEEP_RUNS:
            raise FieldError("grid", f"{total} runs exceed the cap of {MAX_SWEEP_RUNS}")
        paths = list(sweep.grid)
        for point in itertools.product(*sweep.grid.values()):
            tree = sweep.base.model_dump(mode="json")
            if (sweep.split or "validation") == "validation":  # issue 34: a grid compares settings
                tree["budget"].update(validation_budget(tree["budget"]))
            for path, value in zip(paths, point, strict=True):
                try:
                    _set_path(tree, path, value)
                except ConfigError as e:  # a path through a leaf field: perception.omega.x
                    raise FieldError(f"grid.{path[:100]}", str(e)[:300]) from None
            label = ",".join(f"{p.split('.')[-1]}={v}" for p, v in zip(paths, point, strict=True))
            tree["name"] = f"{sweep.base.name} {label}"[:200]
            trees.append(tree)
    if len(trees) > MAX_SWEEP_RUNS:
        raise FieldError("seeds", f"{len(trees)} runs exceed the cap of {MAX_SWEEP_RUNS}")
    configs = []
    refused: list[dict[str, Any]] = []
    for i, tree in enumerate(trees):
        tree["group"] = group
        try:
            configs.append(RunConfig.model_validate(tree))
        except ValidationError as e:  # every check a run makes at start is in this one validation
            point = f"sweep point {i + 1} of {len(trees)} ({tree['name']})"
            for err in e.errors():
                field = ".".join(["base", *(str(p) for p in err["loc"] if p != "__root__")])
                msg = f"{point}: {format_error_line(err)}"
                refused.append({"type": "value_error", "loc": ["body", *field.split(".")], "msg": msg,
                                "field": field, "reason": msg})  # fmt: skip
    if refused:  # each bad point named, under the field it breaks; nothing is queued
        raise HTTPException(status_code=422, detail=refused[:50])
    return group, configs


@router.post("", status_code=201)
def create_sweep(
    sweep: SweepCreate,
    engine: EngineDep,
    request: Request,
    dry_run: Annotated[bool, Query(description="Validate and count the runs; queue nothing.")] = False,
) -> SweepPublic:
    """Expand a grid or a paper table into runs sharing a group; queue them all (or none). With
    ``?dry_run=true`` every point is validated and counted, nothing queued (the page's confirmation)."""
    group, configs = expand(sweep)
    if dry_run:
        return SweepPublic(group=group, count=len(configs), runs=[])
    with write_session(engine) as session:
        runs = [crud.to_public(crud.create_run(session, cfg=cfg)) for cfg in configs]
    wake_dispatcher(request)
    return SweepPublic(group=group, count=len(runs), runs=runs)
