"""`april bench agent`: the ground-truth-state agent (issue 4) on `reach` and `reach_obstacle`, with ablations.

Each row is the full pipeline (``april.pipeline.run``) with the default ``RunConfig`` except
where named, for seeds 0, 1, 2; the figure is the mean over seeds of the average episode length
over the 100 fixed **validation** episodes (:mod:`april.splits`: rows and ablations compare
settings, so they never read the test resets; deterministic actions, failures count 50),
``std_len`` its sample standard deviation over seeds (ddof = 1, None with one seed). Runs execute two at a time in separate processes with
``threads=1`` each (this machine has 2 cores, shared); ``wall_s_per_seed`` is one run's wall time
from exploration to the end of the final evaluation, on that shared machine (the 1-minute load
average at the start is recorded beside it).

Writes results/gt_agent.json and results/gt_agent.md. Keys (a contract): per env (``reach``,
``reach_obstacle``) ``mean_len``, ``std_len``, ``success``, ``sim_episodes``,
``wall_s_per_seed``, ``oracle_len``, ``seeds``, ``per_seed``; and ``ablations`` (on `reach`:
``no_gp``, ``no_her``, ``no_warmup``, ``signed_advantage``, each with ``mean_len`` and
``success``).

Ablations: ``no_gp`` trains on the same 15 simulator episodes (their HER copies included) and no
imagined ones; ``no_her`` sets ``her.enabled=false``; ``no_warmup`` sets ``a2c.warmup_iters=0``;
``signed_advantage`` uses the signed A of eq. (4) (``a2c.positive_advantage=false``) with the
hyper-parameters tuned for the clamped version, so it is not a fair fight on its own.

**The fair signed-advantage comparison** (``april bench agent --signed-tuning``, :func:`run_signed_tuning`):
the clamped default and the signed variant each get the same small tuning budget, :data:`TUNING_GRID`
(learning rate × policy-loss weight × entropy weight, 8 points) on one training seed that no reported
row uses (:data:`TUNING_SEED`), scored on the **validation** resets (:mod:`april.splits`); each
variant's best point then runs on seeds 0, 1, 2 on the test resets. Writes
``results/gt_agent_signed.json`` and ``.md``: the grid's validation scores per variant, the chosen
points, and the test rows with their intervals and the claim "clamped < signed" (:mod:`april.stats`).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import typer

from april import metrics as M
from april import stats
from april.config import RunConfig
from april.metrics import NullSink
from april.results import markdown_table, write_results
from april.splits import VALIDATION_EPISODES, VALIDATION_SEED

log = logging.getLogger(__name__)

TARGETS = {"reach": 2.8, "reach_obstacle": 8.45}  # issue 4 (ours on reach; the paper's on the obstacle)
PAPER = {"reach": 3.10, "reach_obstacle": 8.45}
TARGET_SUCCESS = 0.99
TARGET_SIM_EPISODES = 15
TARGET_WALL_S = 300.0
ABLATIONS: dict[str, dict[str, Any]] = {
    "no_gp": {"use_gp": False},
    "no_her": {"her": {"enabled": False}},
    "no_warmup": {"a2c": {"warmup_iters": 0}},
    "signed_advantage": {"a2c": {"positive_advantage": False}},
}
# The signed-advantage tuning (module doc): the same grid for both variants, on validation.
TUNING_GRID: dict[str, list[float]] = {"lr": [3e-4, 1e-3], "beta": [0.3, 1.0], "entropy": [0.0, 1e-3]}
TUNING_SEED = 100  # a training seed no reported row uses
VARIANTS: dict[str, dict[str, Any]] = {
    "clamped": {"a2c": {"positive_advantage": True}},
    "signed": {"a2c": {"positive_advantage": False}},
}
QUICK: dict[str, Any] = {
    "budget": {"iterations": 4, "imagined_per_iter": 64, "updates_per_iter": 20, "eval_episodes": 20},
    "gp": {"train_iters": 30},
    "a2c": {"warmup_iters": 20},
}


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _one(job: tuple[str, dict[str, Any]]) -> tuple[str, dict[str, float]]:
    """Run one pipeline (in a worker process) and return its FINAL_* metrics."""
    # Lazy on purpose: torch, MuJoCo and gpytorch load in the worker process that trains, not on import.
    import torch

    from april.pipeline import run

    label, overrides = job
    torch.set_num_threads(1)
    cfg = RunConfig.model_validate(overrides)
    with tempfile.TemporaryDirectory(prefix="april-bench-") as tmp:
        final = run(cfg, NullSink(), Path(tmp), resume=False)
    return label, final


def _summary(finals: list[dict[str, float]], seeds: list[int]) -> dict[str, Any]:
    lens = np.array([f[M.FINAL_LEN] for f in finals])
    return {
        "mean_len": float(lens.mean()),
        "std_len": stats.sample_std(lens),  # ddof 1; None with one seed
        "success": float(np.mean([f[M.FINAL_SUCCESS] for f in finals])),
        "sim_episodes": float(max(f[M.FINAL_SIM_EPISODES] for f in finals)),
        "wall_s_per_seed": float(np.mean([f[M.FINAL_WALL_S] for f in finals])),
        "oracle_len": float(np.mean([f[M.FINAL_ORACLE_LEN] for f in finals])),
        "seeds": seeds,
        "per_seed": [
            {"seed": s, "avg_len": f[M.FINAL_LEN], "success": f[M.FINAL_SUCCESS], "wall_s": f[M.FINAL_WALL_S]}
            for s, f in zip(seeds, finals, strict=True)
        ],
    }


Jobs = list[tuple[str, dict[str, Any]]]


def row_jobs(quick: bool, seeds: list[int]) -> tuple[dict[str, dict[str, Any]], Jobs]:
    """The rows and ablations (config overrides by row) and their runs (``row#seed``). They compare
    settings, so they evaluate on the validation resets (april.splits), never the test ones."""
    episodes = QUICK["budget"]["eval_episodes"] if quick else VALIDATION_EPISODES
    base: dict[str, Any] = _merge(
        {"threads": 1, **(QUICK if quick else {})},
        {"budget": {"eval_seed": VALIDATION_SEED, "eval_episodes": episodes}},
    )
    rows: dict[str, dict[str, Any]] = {
        "reach": _merge(base, {"env": {"name": "reach"}}),
        "reach_obstacle": _merge(base, {"env": {"name": "reach_obstacle"}}),
    }
    for name, extra in ABLATIONS.items():
        rows[f"ablation:{name}"] = _merge(rows["reach"], extra)
    jobs = [
        (f"{row}#{s}", _merge(cfg, {"seed": s, "name": row.replace(":", "-")}))
        for row, cfg in rows.items()
        for s in seeds
    ]
    return rows, jobs


def run(quick: bool = False, signed_tuning: bool = False) -> dict[str, Any]:
    """Run every row (3 seeds each; 1 seed and a tiny budget with ``quick``), write the results;
    with ``signed_tuning``, only the fair signed-advantage comparison (:func:`run_signed_tuning`)."""
    if signed_tuning:
        return run_signed_tuning(quick)
    seeds = [0] if quick else [0, 1, 2]
    rows, jobs = row_jobs(quick, seeds)
    episodes = rows["reach"]["budget"]["eval_episodes"]
    load = os.getloadavg()[0]
    log.info("bench agent: %d runs, 2 at a time (load average %.1f)", len(jobs), load)
    results: dict[str, dict[str, float]] = {}
    with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn")) as pool:
        for label, final in pool.map(_one, jobs):
            results[label] = final
            typer.echo(
                f"bench agent: {label} done: { ({k: round(v, 3) for k, v in final.items()}) }", err=True
            )
    per_row = {row: [results[f"{row}#{s}"] for s in seeds] for row in rows}
    out: dict[str, Any] = {"quick": quick, "eval_episodes": episodes, "eval_seed": VALIDATION_SEED,
                           "split": "validation", "load_average_1min_at_start": load}  # fmt: skip
    for env in ("reach", "reach_obstacle"):
        out[env] = _summary(per_row[env], seeds)
    out["ablations"] = {
        name: {k: v for k, v in _summary(per_row[f"ablation:{name}"], seeds).items() if k != "oracle_len"}
        for name in ABLATIONS
    }
    out["targets"] = _targets(out)
    out["load_average_1min_at_end"] = os.getloadavg()[0]
    body = _markdown(out)
    import torch  # noqa: F401  (so that the results' machine line names the torch build)

    write_results("gt_agent", out, body, title="Ground-truth-state agent (A2C + GP + HER)")
    typer.echo(body)
    return out


def _targets(out: dict[str, Any]) -> dict[str, Any]:
    """Each target with the measured figure, whether it is met and by how much it is missed."""
    r, o = out["reach"], out["reach_obstacle"]
    checks = {
        "reach.mean_len<=2.8": (r["mean_len"], TARGETS["reach"], r["mean_len"] <= TARGETS["reach"]),
        "reach.success>=0.99": (r["success"], TARGET_SUCCESS, r["success"] >= TARGET_SUCCESS),
        "reach.sim_episodes<=15": (
            r["sim_episodes"],
            TARGET_SIM_EPISODES,
            r["sim_episodes"] <= TARGET_SIM_EPISODES,
        ),
        "reach.wall_s_per_seed<=300": (
            r["wall_s_per_seed"],
            TARGET_WALL_S,
            r["wall_s_per_seed"] <= TARGET_WALL_S,
        ),
        "reach_obstacle.mean_len<=8.45": (
            o["mean_len"],
            TARGETS["reach_obstacle"],
            o["mean_len"] <= TARGETS["reach_obstacle"],
        ),
    }
    return {
        k: {"value": v, "target": t, "met": bool(ok), "gap": 0.0 if ok else abs(v - t)}
        for k, (v, t, ok) in checks.items()
    }


def _std(s: dict[str, Any]) -> str:
    return "– (1 seed)" if s["std_len"] is None else f"{s['std_len']:.3f}"


def _markdown(out: dict[str, Any]) -> str:
    rows = []
    for env in ("reach", "reach_obstacle"):
        s = out[env]
        rows.append(
            {
                "env": env,
                "avg length (mean ± std over seeds)": f"{s['mean_len']:.3f} ± {_std(s)}",
                "success": f"{s['success']:.1%}",
                "oracle": f"{s['oracle_len']:.3f}",
                "paper": PAPER[env],
                "sim episodes": int(s["sim_episodes"]),
                "wall s / seed": f"{s['wall_s_per_seed']:.0f}",
            }
        )
    abl = [
        {
            "ablation (reach)": name,
            "avg length": f"{a['mean_len']:.3f} ± {_std(a)}",
            "success": f"{a['success']:.1%}",
        }
        for name, a in out["ablations"].items()
    ]
    abl.insert(
        0,
        {
            "ablation (reach)": "full (default)",
            "avg length": rows[0]["avg length (mean ± std over seeds)"],
            "success": rows[0]["success"],
        },
    )
    tgt = [
        {
            "target": k,
            "value": f"{v['value']:.3f}",
            "target value": v["target"],
            "met": "yes" if v["met"] else "no",
            "gap": f"{v['gap']:.3f}",
        }
        for k, v in out["targets"].items()
    ]
    seeds = ", ".join(str(s) for s in out["reach"]["seeds"])
    return (
        f"Seeds {seeds}; {out['eval_episodes']} fixed validation episodes per seed (reset seeds from "
        f"{out.get('eval_seed', VALIDATION_SEED)}: the rows compare settings, so they never read the test resets), "
        "deterministic actions; "
        f"failures count 50. Runs two at a time, threads=1 each, on a shared 2-core machine "
        f"(1-min load average at start: {out['load_average_1min_at_start']:.1f}).\n\n"
        + markdown_table(rows)
        + "\n"
        + markdown_table(abl)
        + "\n"
        + markdown_table(tgt)
    )


def grid_points() -> list[dict[str, float]]:
    """Every point of :data:`TUNING_GRID` (a2c fields), in a fixed order."""
    from itertools import product

    keys = list(TUNING_GRID)
    return [dict(zip(keys, values, strict=True)) for values in product(*(TUNING_GRID[k] for k in keys))]


def tuning_jobs(quick: bool = False) -> list[tuple[str, dict[str, Any]]]:
    """The tuning runs: each variant × each grid point, training seed :data:`TUNING_SEED`, scored on
    the validation resets (never the test ones)."""
    base: dict[str, Any] = {"threads": 1, "env": {"name": "reach"}, **(QUICK if quick else {})}
    episodes = QUICK["budget"]["eval_episodes"] if quick else VALIDATION_EPISODES
    jobs = []
    for variant, extra in VARIANTS.items():
        for i, point in enumerate(grid_points()):
            cfg = _merge(
                _merge(base, extra), {"a2c": point, "seed": TUNING_SEED, "name": f"tune-{variant}-{i}"}
            )
            cfg = _merge(cfg, {"budget": {"eval_seed": VALIDATION_SEED, "eval_episodes": episodes}})
            jobs.append((f"{variant}#{i}", cfg))
    return jobs


def best_points(scores: dict[str, float]) -> dict[str, dict[str, float]]:
    """Each variant's grid point with the shortest validation episodes (``scores``: ``variant#i`` → avg_len;
    ties: the earlier point)."""
    points = grid_points()
    out = {}
    for variant in VARIANTS:
        i = min(range(len(points)), key=lambda j: (scores[f"{variant}#{j}"], j))
        out[variant] = points[i]
    return out


def run_signed_tuning(quick: bool = False) -> dict[str, Any]:
    """Tune both variants alike on validation, then test each one's best point (module doc)."""
    jobs = tuning_jobs(quick)
    seeds = [0] if quick else [0, 1, 2]
    log.info("bench agent --signed-tuning: %d tuning runs, then %d test runs", len(jobs), 2 * len(seeds))
    with ProcessPoolExecutor(max_workers=2, mp_context=mp.get_context("spawn")) as pool:
        tuned = dict(pool.map(_one, jobs))
        scores = {label: final[M.FINAL_LEN] for label, final in tuned.items()}
        best = best_points(scores)
        base: dict[str, Any] = {"threads": 1, "env": {"name": "reach"}, **(QUICK if quick else {})}
        tests = [
            (f"{v}#{s}", _merge(_merge(base, VARIANTS[v]), {"a2c": best[v], "seed": s, "name": f"test-{v}"}))
            for v in VARIANTS
            for s in seeds
        ]
        finals = dict(pool.map(_one, tests))
    rows = {}
    for v in VARIANTS:
        lens = [finals[f"{v}#{s}"][M.FINAL_LEN] for s in seeds]
        summary = stats.summarise(lens)
        rows[v] = {**summary.as_dict(), "per_seed": lens, "point": best[v],
                   "success": float(np.mean([finals[f"{v}#{s}"][M.FINAL_SUCCESS] for s in seeds]))}  # fmt: skip
    claim = stats.compare_claim("clamped < signed", rows["clamped"]["per_seed"], rows["signed"]["per_seed"])
    points = grid_points()
    out: dict[str, Any] = {
        "quick": quick,
        "grid": TUNING_GRID,
        "tuning_seed": TUNING_SEED,
        "validation": {
            v: [{"point": p, "avg_len": scores[f"{v}#{i}"]} for i, p in enumerate(points)] for v in VARIANTS
        },
        "test": rows,
        "claims": [claim.as_dict()],
    }
    table = [
        {"variant": v, "a2c": ", ".join(f"{k}={x:g}" for k, x in r["point"].items()),
         "test avg length [95%]": stats.format_interval(r["mean"], r["ci_low"], r["ci_high"]),
         "success": f"{r['success']:.1%}",
         "best validation": f"{min(e['avg_len'] for e in out['validation'][v]):.3f}"}
        for v, r in rows.items()
    ]  # fmt: skip
    body = (
        f"Both variants tuned alike: {len(points)} a2c points ({', '.join(TUNING_GRID)}) on training seed "
        f"{TUNING_SEED}, scored on the validation resets; each best point tested on seeds "
        f"{', '.join(map(str, seeds))} (test resets).\n\n"
        + markdown_table(table)
        + f"\nClaim {claim.claim}: diff {stats.format_interval(claim.diff, claim.ci_low, claim.ci_high)}, "
        f"p_improve {claim.p_improve:.2f}: **{claim.verdict}**.\n"
    )
    import torch  # noqa: F401  (so that the results' machine line names the torch build)

    write_results("gt_agent_signed" + ("_quick" if quick else ""), out, body,
                  title="Signed vs clamped advantage, both tuned on validation")  # fmt: skip
    typer.echo(body)
    return out
