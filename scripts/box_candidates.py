"""Fit some of `april bench perception`'s box candidates alone (issue 33), as ``box_candidates`` fits them.

The same `reach_obstacle` exploration (seed 3,000,000, ``explore_total`` episodes, the candidate's own
explore options), the same (8,6) fit and the same :func:`april.bench.box.measure_box` on the same
validation frames; one JSON line per candidate appended to ``--out`` as it finishes (nothing under
results/: those come only from ``april bench``). For when the whole bench (~17+ min) does not fit.

    .venv/bin/python scripts/box_candidates.py --out out/box_driver.jsonl "(d) ..." "(e) ..."
    .venv/bin/python scripts/box_candidates.py '{"explore.box_resamples": 8, "perception.box_weight": 100}'
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import typer

from april.bench.box import box_frames, measure_box
from april.bench.perception import BOX_CANDIDATES
from april.config import load_config
from april.envs.dataset import collect_random, explore_options
from april.metrics import NullSink
from april.splits import VALIDATION_EPISODES
from april.variants import fit_perception


def main(names: list[str], out: Path = Path("out/box_driver.jsonl"), quick: bool = False) -> None:
    base = {"env.name": "reach_obstacle", "input": "perceived", "perception.n": 8, "perception.m": 6}
    quick_fit = {"perception.epochs": 2} if quick else {}
    cfg = load_config(overrides={**base, **quick_fit})
    episodes = 3 if quick else cfg.explore_total
    frames = box_frames(cfg.env, 30 if quick else VALIDATION_EPISODES, 5 if quick else 30)
    out.parent.mkdir(parents=True, exist_ok=True)
    for name in names:
        overrides = (
            BOX_CANDIDATES[name] if name in BOX_CANDIDATES else json.loads(name)
        )  # or a JSON override dict
        c = load_config(overrides={**base, **quick_fit, **overrides})
        t0 = time.perf_counter()
        ds = collect_random(c.env, episodes, seed=3_000_000, **explore_options(c.explore))
        collect_s = time.perf_counter() - t0
        model, report = fit_perception(c, ds, NullSink(), None)
        row = {
            "name": name,
            **measure_box(model, frames),
            "fit_s": report["fit_s"],
            "collect_s": collect_s,
            "frames": len(ds.perception_frames()[0]),
            "renders": ds.renders,
            "overrides": overrides,
            "load_avg_1m": os.getloadavg()[0],
            "quick": quick,
        }
        with out.open("a") as f:
            f.write(json.dumps(row, default=float) + "\n")
        typer.echo(json.dumps({k: row[k] for k in row if not isinstance(row[k], dict | list)}, default=float))


if __name__ == "__main__":
    typer.run(main)
