"""`april bench speed`: one seed of Table 2 under the old recipe and the new, timed side by side.

For each seed, Table 2's four rows run twice in this one run, first with the recipe ``v1`` (the
results up to 2026-12-16, :mod:`april.recipes`) and then with the defaults, exactly as
``april reproduce --table 2`` runs them (the s̄ policy trained once and shared by the gt and
ω > 0 rows), except that every final evaluation uses the **validation** resets
(:data:`april.splits.VALIDATION_SEED`), never the test ones. Then the ``quick`` preset's perceived
run, and, with ``--table3``, Table 3's rows once under the new recipe (the defaults). Each seed's rows
run as ``april reproduce --jobs 2`` runs one seed (:data:`LANES`).

Keys (a contract, issue 20): ``rows.<row>.old_s`` / ``new_s`` (the row's wall seconds as the table
reports them: a derived row's own fit and test plus the shared run), ``rows.<row>.phases``
(``old`` / ``new``: seconds per phase — explore, fit_gp, fit_perception, rl, evaluate — that the
row itself spent; a derived row's shared phases are its base row's), ``fit_perception_speedup``
(all auto-encoder fits of a seed, old / new), ``seed_speedup`` (the seed's wall time, old / new),
``quality`` (per recipe and row, per seed: avg_len, success, and for rows with semantic dims the
perceived gripper and goal error in cm on frames along the oracle's paths of the validation resets),
``seed_s`` (per recipe, per seed), ``quick_preset`` and ``table3_new_s``.

With ``--device cuda`` (or ``auto`` on a machine with a GPU) both recipes train there and the results
go to ``results/speed_cuda.*``; ``--quick`` is a smoke run of this benchmark (``speed_quick.*``).
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import typer

from april import metrics as M
from april.config import EnvConfig, load_config
from april.metrics import NullSink
from april.recipes import recipe
from april.reproduce import QUICK, run_table
from april.results import markdown_table, write_results
from april.splits import VALIDATION_EPISODES, VALIDATION_SEED

# torch, MuJoCo and gpytorch (april.pipeline, april.perception, april.bench.perception) are imported
# inside the functions that time them, on purpose: the report helpers load without them (tests/test_speed.py).
log = logging.getLogger(__name__)
RECIPES = ("v1", "default")  # old, new
PHASES = ("explore", "fit_gp", "fit_perception", "rl", "evaluate")
_RL = (M.PHASE_IMAGINE, M.PHASE_RELABEL, M.PHASE_UPDATE)
TARGETS = {"fit_perception_speedup": 4.0, "seed_speedup": 3.0, "table2_seed_s": 300.0, "table3_seed_s": 420.0}
QUICK_TARGET_S, QUICK_TARGET_SUCCESS = 90.0, 0.9
ORACLE_EPISODES = 30  # validation resets whose oracle frames measure the perceived error
# a seed's rows run as `april reproduce --jobs 2` runs one seed: the rows that train a policy of their
# own beside the base run (april.reproduce.run_seed's lanes), both recipes alike
LANES = min(2, os.cpu_count() or 1)


def row_key(row: Any) -> str:
    """``gt``, ``perceived_n6_m6_w1.0``, ...: a results key per Table 2 row."""
    key = row.input if row.n is None else f"{row.input}_n{row.n}_m{row.m}_w{row.omega}".replace("+", "_")
    return key + (f"_{row.budget}_budget" if row.budget else "")


def phase_seconds(seconds: dict[str, float]) -> dict[str, float]:
    """A _PhaseTimer's seconds grouped into the bench's phases (imagine + relabel + update = rl)."""
    return {
        "explore": seconds.get(M.PHASE_EXPLORE, 0.0),
        "fit_gp": seconds.get(M.PHASE_FIT_GP, 0.0),
        "fit_perception": seconds.get(M.PHASE_FIT_PERCEPTION, 0.0),
        "rl": sum(seconds.get(p, 0.0) for p in _RL),
        "evaluate": seconds.get(M.PHASE_EVALUATE, 0.0),
    }


def recipe_overrides(name: str, quick: bool, device: str) -> dict[str, Any]:
    """A recipe as reproduce overrides, on the validation resets; under ``quick`` the smoke budget's
    own sizes win over the recipe's."""
    extra = {k: v for k, v in recipe(name).items() if not (quick and k in QUICK)}
    extra.update({"budget.eval_seed": VALIDATION_SEED, "device": device})
    if not quick:
        extra["budget.eval_episodes"] = VALIDATION_EPISODES
    return extra


def perceived_error_cm(run_dir: Path, frames: np.ndarray, states: np.ndarray) -> dict[str, float] | None:
    """Mean gripper and goal error (cm, over axes and frames) of the run folder's auto-encoder."""
    from april.perception import ARTIFACT_MODEL, PerceptionModel

    path = run_dir / ARTIFACT_MODEL
    if not path.exists():
        return None
    model = PerceptionModel.load(path)
    if model.m < 6:
        return None
    err = np.abs(model.encode(frames)[:, :6] - states[:, :6]).mean(axis=0) * 100
    return {"grip_cm": float(err[:3].mean()), "goal_cm": float(err[3:].mean())}


def table_seed(
    table: int, seed: int, recipe_name: str, quick: bool, device: str, work: Path, oracle: tuple
) -> dict[str, Any]:
    """One seed of ``table`` under one recipe: wall seconds, and per row its seconds, phases, quality."""
    rows: dict[str, Any] = {}

    def on_row(rep: Any) -> None:
        phases = phase_seconds(rep.phases)
        q = {"avg_len": rep.final[M.FINAL_LEN], "success": rep.final[M.FINAL_SUCCESS]}
        if rep.row.input != "gt":
            q.update(perceived_error_cm(rep.run_dir, *oracle) or {})
        rows[row_key(rep.row)] = {"wall_s": rep.final[M.FINAL_WALL_S], "phases": phases, "quality": q,
                                  "base": None if rep.base is None else row_key(rep.base)}  # fmt: skip

    t0 = time.perf_counter()
    run_table(
        table, 1, quick, extra=recipe_overrides(recipe_name, quick, device),
        work_dir=work / f"t{table}-{recipe_name}-seed{seed}", seed_ids=[seed], on_row=on_row, jobs=LANES,
    )  # fmt: skip
    total = time.perf_counter() - t0
    for r in rows.values():  # a derived row's shared phases are its base's
        if r["base"] is not None:
            base = rows[r["base"]]["phases"]
            r["phases"] = {
                p: r["phases"][p] if p in ("fit_perception", "evaluate") else base[p] for p in PHASES
            }
    return {"total_s": total, "rows": rows}


def quick_preset_run(device: str, quick: bool, work: Path) -> dict[str, Any]:
    """The ``quick`` preset's perceived reach run, evaluated on the validation resets."""
    from april.pipeline import run

    over: dict[str, Any] = {"budget.eval_seed": VALIDATION_SEED, "device": device}
    if quick:
        over.update({"budget.iterations": 2, "perception.epochs": 1, "budget.eval_episodes": 5,
                     "budget.eval_every_episodes": 3})  # fmt: skip
    cfg = load_config(overrides=over, preset="quick")
    t0 = time.perf_counter()
    final = run(cfg, NullSink(), work / "quick-preset", resume=False)
    return {"wall_s": time.perf_counter() - t0, "avg_len": final[M.FINAL_LEN], "success": final[M.FINAL_SUCCESS],
            "eval_episodes": cfg.budget.eval_episodes}  # fmt: skip


PARTS = ("quick", "table3")  # what `--only` re-measures on its own


def run(
    quick: bool = False, seeds: int = 1, device: str = "auto", table3: bool = False, only: str | None = None
) -> dict[str, Any]:
    """Time both recipes on ``seeds`` seeds of Table 2; write results/speed{_cuda,_quick}.{json,md}.
    ``only`` (``quick``, ``table3`` or both, comma-separated): re-measure those parts alone and carry
    the rest from the results file already there (:func:`remeasure`)."""
    import torch

    from april.bench.perception import oracle_frames
    from april.pipeline import resolve_device

    dev = resolve_device(device)
    name = "speed" + ("_cuda" if dev == "cuda" else "") + ("_quick" if quick else "")
    if only is not None:
        return remeasure(name, only, quick, dev)
    load = os.getloadavg()[0]
    oracle = oracle_frames(EnvConfig(), 3 if quick else ORACLE_EPISODES, VALIDATION_SEED)
    per: dict[str, list[dict[str, Any]]] = {r: [] for r in RECIPES}
    with tempfile.TemporaryDirectory(prefix="april-bench-speed-") as tmp:
        work = Path(tmp)
        for seed in range(seeds):
            for name in RECIPES:  # old and new in the same process, one after the other
                typer.echo(f"table 2 seed {seed}, recipe {name} …", err=True)
                per[name].append(table_seed(2, seed, name, quick, dev, work, oracle))
        typer.echo("the quick preset …", err=True)
        quick_run = quick_preset_run(dev, quick, work)
        t3 = None
        if table3:
            typer.echo("table 3 seed 0, new recipe …", err=True)
            t3 = table_seed(3, 0, "default", quick, dev, work, oracle)
    data = summarise(per, quick_run, t3)
    data.update(device=dev, seeds=seeds, quick=quick, load_avg_1m=load, threads=torch.get_num_threads(),
                validation_seed=VALIDATION_SEED)  # fmt: skip
    write_results(name, data, report(data), title="Speed: old and new recipe, side by side")
    typer.echo(report(data))
    return data


def remeasure(name: str, only: str, quick: bool, dev: str, results_dir: Path | None = None) -> dict[str, Any]:
    """Re-measure the parts named in ``only`` (:data:`PARTS`) after a change that touches them alone,
    keep every other figure of results/NAME.json as its run measured it, and say which figures come
    from which run (``remeasured``: part → date, command and load; ``measured``: the full run's)."""
    from april.bench.perception import oracle_frames
    from april.results import RESULTS_DIR, meta

    parts = [p.strip() for p in only.split(",") if p.strip()]
    unknown = [p for p in parts if p not in PARTS]
    if unknown or not parts:
        raise ValueError(f"--only: one or more of {', '.join(PARTS)}, comma-separated; got {only!r}")
    path = Path(results_dir or RESULTS_DIR) / f"{name}.json"
    if not path.is_file():
        raise ValueError(f"--only needs {path} from a full `april bench speed` run to carry the rest from")
    data = json.loads(path.read_text())
    old_meta = data.pop("meta")
    data.setdefault("measured", {k: old_meta[k] for k in ("command", "date")})
    again = data.setdefault("remeasured", {})

    def stamp(part: str) -> None:  # when the part starts, and the machine's load then
        m = meta()
        again[part] = {"command": m["command"], "date": m["date"], "load_avg_1m": os.getloadavg()[0]}

    with tempfile.TemporaryDirectory(prefix="april-bench-speed-") as tmp:
        work = Path(tmp)
        if "quick" in parts:
            typer.echo("the quick preset …", err=True)
            stamp("quick")
            data["quick_preset"] = quick_preset_run(dev, quick, work)
        if "table3" in parts:
            typer.echo("table 3 seed 0, new recipe …", err=True)
            stamp("table3")
            oracle = oracle_frames(EnvConfig(), 3 if quick else ORACLE_EPISODES, VALIDATION_SEED)
            data["table3_new"] = table_seed(3, 0, "default", quick, dev, work, oracle)
            data["table3_new_s"] = data["table3_new"]["total_s"]
    write_results(
        name, data, report(data), title="Speed: old and new recipe, side by side", results_dir=results_dir
    )
    typer.echo(report(data))
    return data


def _mean(xs: list[float]) -> float:
    return float(np.mean(xs)) if xs else float("nan")


def summarise(per: dict[str, list[dict[str, Any]]], quick_run: dict[str, Any], t3: dict | None) -> dict:
    """The contract keys from the per-seed measurements (module doc)."""
    old, new = RECIPES
    keys = list(per[new][0]["rows"])
    rows = {}
    for k in keys:
        rows[k] = {
            "old_s": _mean([s["rows"][k]["wall_s"] for s in per[old]]),
            "new_s": _mean([s["rows"][k]["wall_s"] for s in per[new]]),
            "phases": {
                r: {p: _mean([s["rows"][k]["phases"][p] for s in per[r]]) for p in PHASES} for r in RECIPES
            },
        }
        rows[k]["speedup"] = rows[k]["old_s"] / max(rows[k]["new_s"], 1e-9)

    def fit_s(r: str) -> float:
        return _mean([sum(row["phases"]["fit_perception"] for row in s["rows"].values()) for s in per[r]])

    seed_s = {r: [s["total_s"] for s in per[r]] for r in RECIPES}
    quality = {
        r: {k: {q: [s["rows"][k]["quality"].get(q, float("nan")) for s in per[r]]
                for q in ("avg_len", "success", "grip_cm", "goal_cm")} for k in keys}
        for r in RECIPES
    }  # fmt: skip
    return {
        "rows": rows,
        "fit_perception_s": {r: fit_s(r) for r in RECIPES},
        "fit_perception_speedup": fit_s(old) / max(fit_s(new), 1e-9),
        "seed_s": seed_s,
        "seed_speedup": _mean(seed_s[old]) / max(_mean(seed_s[new]), 1e-9),
        "quality": quality,
        "quick_preset": quick_run,
        "table3_new_s": None if t3 is None else t3["total_s"],
        "table3_new": t3,
        "targets": TARGETS,
    }


def _spread(xs: list[float]) -> str:
    xs = [x for x in xs if x == x]
    if not xs:
        return "–"
    return f"{np.mean(xs):.2f}" if len(xs) == 1 else f"{np.mean(xs):.2f} [{min(xs):.2f}, {max(xs):.2f}]"


def report(d: dict[str, Any]) -> str:
    """The markdown body: per-row times, phases, quality, and each target with its gap."""
    old, new = RECIPES
    time_rows = [
        {"row": k, "old s": r["old_s"], "new s": r["new_s"], "speedup": r["speedup"],
         **{f"new {p}": r["phases"][new][p] for p in PHASES}}
        for k, r in d["rows"].items()
    ]  # fmt: skip
    qual_rows = [
        {"row": k, "recipe": rec, **{q: _spread(d["quality"][rec][k][q]) for q in ("avg_len", "success", "grip_cm", "goal_cm")}}
        for k in d["rows"] for rec in RECIPES
    ]  # fmt: skip
    seed_new = _mean(d["seed_s"][new])
    qp = d["quick_preset"]

    def line(ok: bool, text: str) -> str:
        return f"- [{'x' if ok else ' '}] {text}"

    lines = [
        line(d["fit_perception_speedup"] >= TARGETS["fit_perception_speedup"],
             f"fit_perception_speedup {d['fit_perception_speedup']:.2f}× ≥ 4× "
             f"({d['fit_perception_s'][old]:.0f} s → {d['fit_perception_s'][new]:.0f} s per seed)"),
        line(d["seed_speedup"] >= TARGETS["seed_speedup"],
             f"seed_speedup {d['seed_speedup']:.2f}× ≥ 3× ({_mean(d['seed_s'][old]):.0f} s → {seed_new:.0f} s)"),
        line(seed_new <= TARGETS["table2_seed_s"],
             f"Table 2 seed {seed_new / 60:.1f} min ≤ 5 min (gap {(seed_new - TARGETS['table2_seed_s']) / 60:+.1f} min)"),
        line(qp["wall_s"] <= QUICK_TARGET_S and qp["success"] >= QUICK_TARGET_SUCCESS,
             f"quick preset {qp['wall_s']:.0f} s ≤ 90 s, success {qp['success']:.0%} ≥ 90% "
             f"(avg_len {qp['avg_len']:.2f} on {qp['eval_episodes']} validation resets)"),
    ]  # fmt: skip
    if d["table3_new_s"] is not None:
        t3 = d["table3_new_s"]
        lines.append(
            line(t3 <= TARGETS["table3_seed_s"], f"Table 3 seed {t3 / 60:.1f} min ≤ 7 min (new recipe)")
        )
    else:
        lines.append("- [ ] Table 3 seed ≤ 7 min: not measured in this run (`--table3`)")
    again = [
        f"- `{part}` re-measured on {r['date']} (`{r['command']}`, 1-minute load average {r['load_avg_1m']:.1f}); "
        f"every other figure from the full run of {d['measured']['date']} (`{d['measured']['command']}`)."
        for part, r in d.get("remeasured", {}).items()
    ]
    return "\n".join(
        [
            *([*again, ""] if again else []),
            f"Table 2, {d['seeds']} seed(s), each row under the old recipe (`--preset v1`) and the new "
            f"(the defaults) in the same process on `{d['device']}`, each seed's rows in {LANES} lanes (as "
            f"`april reproduce --jobs {LANES}` runs one seed); final evaluations on the "
            f"{VALIDATION_EPISODES} validation resets from {d['validation_seed']}. 1-minute load average at "
            f"the start: {d['load_avg_1m']:.1f}{' — QUICK smoke budget, not a result' if d['quick'] else ''}.",
            "",
            "## Seconds per row (mean over seeds) and the new recipe's phases",
            "",
            markdown_table(time_rows),
            "## Quality on the validation resets (mean [min, max] over seeds)",
            "",
            "avg_len and success of the final evaluation; grip_cm / goal_cm: the perceived gripper and goal "
            f"error along the oracle's paths of {ORACLE_EPISODES} validation resets (rows with six semantic dims).",
            "",
            markdown_table(qual_rows),
            "## Targets",
            "",
            *lines,
            "",
        ]
    )
