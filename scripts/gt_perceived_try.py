"""Table 3's gt+perceived row with and without ``perception.unconditioned_box`` (issue 33's try), on the
validation resets; one JSON line per (arm, seed) appended to ``--out`` as it finishes, then the paired
difference over the seeds (nothing under results/: those come only from ``april bench`` / ``april
reproduce``). Each run is the row's own config (``april.reproduce.rows.row_config``: the latent budget,
190 simulator episodes) with ``budget.eval_seed`` on the validation resets and one thread; run two
arms side by side on a 2-core machine:

    .venv/bin/python scripts/gt_perceived_try.py --arm plain --seeds 0,1,2,3,4 &
    .venv/bin/python scripts/gt_perceived_try.py --arm box --seeds 0,1,2,3,4
    .venv/bin/python scripts/gt_perceived_try.py --report
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import typer

from april.splits import VALIDATION_SEED

ARMS = {"plain": {}, "box": {"perception.unconditioned_box": True}}


def main(
    arm: str = "plain",
    seeds: str = "0,1,2,3,4",
    out: Path = Path("out/gt_perceived_try.jsonl"),
    work: Path = Path("out/gt_perceived_try"),
    report: bool = False,
) -> None:
    if report:
        _report(out)
        return
    if arm not in ARMS:
        raise typer.BadParameter(f"--arm: one of {', '.join(ARMS)}, not {arm!r}")
    import torch._dynamo  # noqa: F401  (before the first EGL render: see april/__init__.py)

    from april.metrics import FINAL_LEN, FINAL_SUCCESS, NullSink
    from april.pipeline import run
    from april.reproduce.rows import Row, row_config

    row = Row(3, "reach_obstacle", "gt+perceived", 6, 0, 0.0, 5.44)
    out.parent.mkdir(parents=True, exist_ok=True)
    for seed in (int(s) for s in seeds.split(",")):
        cfg = row_config(
            row, seed, False, extra={**ARMS[arm], "budget.eval_seed": VALIDATION_SEED, "threads": 1}
        )
        t0 = time.perf_counter()
        final = run(cfg, NullSink(), work / f"{arm}-seed{seed}", resume=False)
        line = {"arm": arm, "seed": seed, "avg_len": final[FINAL_LEN], "success": final[FINAL_SUCCESS],
                "wall_s": time.perf_counter() - t0, "load_avg_1m": os.getloadavg()[0]}  # fmt: skip
        with out.open("a") as f:
            f.write(json.dumps(line) + "\n")
        typer.echo(json.dumps(line))


def _report(out: Path) -> None:
    from april.stats import p_improve, paired_t_ci

    rows = [json.loads(line) for line in out.read_text().splitlines() if line.strip()]
    by = {a: {r["seed"]: r["avg_len"] for r in rows if r["arm"] == a} for a in ARMS}
    seeds = sorted(set(by["plain"]) & set(by["box"]))
    a, b = np.array([by["box"][s] for s in seeds]), np.array([by["plain"][s] for s in seeds])
    ci = paired_t_ci(a - b)
    typer.echo(json.dumps({"seeds": seeds, "box": a.tolist(), "plain": b.tolist(), "box_mean": a.mean(),
                           "plain_mean": b.mean(), "diff": float((a - b).mean()), "ci": ci,
                           "p_improve": p_improve(a, b)}))  # fmt: skip


if __name__ == "__main__":
    typer.run(main)
