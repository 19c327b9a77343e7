"""`april reproduce --atlas`: the ω × (n − m) space the paper shows four points of.

Points (:data:`april.reproduce.rows.ATLAS`, 5 seeds each, the test split): ``reach`` (6,6) over
ω ∈ {0, 0.1, 0.25, 0.5, 1, 2, 4}; ``reach_obstacle`` n − m ∈ {0, 2, 4, 6} at m = 6, ω = 1 (all at
the latent rows' budget, so n − m = 0 is the budget-matched (6,6)), and ω ∈ {0.25, 1, 4} at (8,6).
The points are tables of ``april reproduce`` (4: reach, 5: reach_obstacle) and run through its
machinery: a seed's rows share its exploration (and on reach the s̄ policy, each ω fitting its own
auto-encoder, as Table 2's ω rows do), ``--jobs`` seeds at a time (one seed: its rows in lanes),
``--state`` keeps finished seeds, and every (point, seed) is a run of the dashboard's database in
group ``atlas-reach`` / ``atlas-reach_obstacle``, so its sensitivity view (Compare page) shows them.

Each point: the mean over seeds and the rows' 95% interval (:func:`april.stats.summarise`);
each claim (:data:`april.reproduce.rows.ATLAS_CLAIMS`: "more free dims help on the obstacle", "ω
matters above 0.1") judged by the seed-unit rule (:func:`april.stats.compare_claim`). Writes
``results/atlas.json``, ``.md``, ``.csv`` and ``atlas_<env>.png`` (mean with its 95% band);
``--quick`` runs the smoke atlas (2 reach points, smoke budget) into ``atlas_quick.*``.
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path
from typing import Any

from april import stats
from april.reproduce.report import EPISODES, claims
from april.reproduce.rows import ATLAS_TABLES, row_config, table_rows
from april.reproduce.running import RowStore, run_table
from april.results import RESULTS_DIR, markdown_table, write_results
from april.splits import split_meta

SEEDS = 5
FULL, SMOKE = (4, 5), (6,)
POINT_KEYS = ["env", "n", "m", "omega", "budget", "seeds", "mean_len", "ci_low", "ci_high", "success",
              "std_len", "sim_episodes", "wall_s", "per_seed"]  # fmt: skip


def group(table: int, quick: bool) -> str:
    """The dashboard group of an atlas table's runs: ``atlas-reach``, ``atlas-reach_obstacle``,
    ``atlas-smoke-quick``."""
    return ATLAS_TABLES[table].replace("_", "-", 1) + ("-quick" if quick else "")


def main(
    *,
    quick: bool = False,
    seeds: int = SEEDS,
    jobs: int = 1,
    state_dir: Path | None = None,
    store: RowStore | None = None,
    store_factory: Any = None,
    results_dir: Path | None = None,
    work_dir: Path | None = None,
    extra: dict[str, Any] | None = None,
    command: str | None = None,
    bar: Any = None,
) -> dict[str, Any]:
    """Run the atlas (module doc) and write its files; returns what ``atlas.json`` holds."""
    from tqdm.auto import tqdm

    tables = SMOKE if quick else FULL
    t0 = time.perf_counter()
    own_bar = bar is None
    bar = (
        tqdm(total=sum(len(table_rows(t)) for t in tables) * seeds, desc="atlas", unit="point-seed")
        if own_bar
        else bar
    )
    done: dict[int, list[dict[str, Any]]] = {}
    for t in tables:
        ex = {**(extra or {}), "group": group(t, quick)}

        def partial(rows: list[dict[str, Any]], t: int = t) -> None:
            write_atlas(
                {**done, t: rows}, seeds, quick, time.perf_counter() - t0, results_dir, command, extra
            )

        done[t] = run_table(
            t, seeds, quick, extra=ex, work_dir=work_dir / f"atlas{t}" if work_dir else None, bar=bar,
            on_update=partial, store=store, jobs=jobs, state_dir=state_dir, store_factory=store_factory,
        )  # fmt: skip
    if own_bar:
        bar.close()
    return write_atlas(done, seeds, quick, time.perf_counter() - t0, results_dir, command, extra)


def write_atlas(
    done: dict[int, list[dict[str, Any]]],
    seeds: int,
    quick: bool,
    wall_s: float,
    results_dir: Path | None,
    command: str | None,
    extra: dict[str, Any] | None,
) -> dict[str, Any]:
    """``atlas.json`` / ``.md`` / ``.csv`` and the plots from the tables run so far."""
    out = Path(results_dir or RESULTS_DIR)
    name = "atlas_quick" if quick else "atlas"
    points = [{**r, "group": group(t, quick)} for t, rows in done.items() for r in rows]
    judged = [c for t, rows in done.items() for c in claims(t, rows)]
    first = row_config(table_rows(next(iter(done)))[0], 0, quick, extra).budget
    split = split_meta(first.eval_seed, first.eval_episodes)
    out.mkdir(parents=True, exist_ok=True)
    with (out / f"{name}.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=POINT_KEYS)
        w.writeheader()
        for p in points:
            w.writerow({k: "" if p[k] is None else p[k] for k in POINT_KEYS})
    plots = plot(points, out, name)
    expected = sum(len(table_rows(t)) for t in (SMOKE if quick else FULL)) * seeds
    have = sum(p["seeds"] for p in points)
    body = [
        *(
            [f"**INCOMPLETE**: {have} of {expected} point-seeds done when this was written.", ""]
            if have < expected
            else []
        ),
        f"Average episode length (lower is better; 50 on failure) over the **{split['split']}** resets, {seeds} "
        "seed(s) a point: mean over seeds `[95% interval]` (a bootstrap over seeds × test episodes, "
        "`april.stats`), success rate. Runs: dashboard groups "
        f"{', '.join(sorted({p['group'] for p in points}))} (Compare → sensitivity)"
        f"{' — QUICK smoke budget, not a result' if quick else ''}.",
        "",
        markdown_table(
            [
                {
                    "env": p["env"],
                    "n": p["n"],
                    "m": p["m"],
                    "n − m": p["n"] - p["m"],
                    "ω": p["omega"],
                    "budget": p["budget"],
                    "seeds": p["seeds"],
                    "mean_len [95%]": stats.format_interval(p["mean_len"], p["ci_low"], p["ci_high"]),
                    "success": "–" if math.isnan(p["success"]) else f"{p['success']:.1%}",
                }
                for p in points
            ]
        ),  # fmt: skip
        "## Claims",
        "",
        f"Each judged on the paired difference A − B over seeds ({stats.CLAIM_METHOD}): **holds** (the "
        "interval lies below 0), **reversed** (above 0: the setting matters, the other way), **not resolved**, "
        f"**too few seeds** (under {stats.MIN_CLAIM_SEEDS}).",
        "",
        markdown_table(
            [
                {
                    "claim": c["claim"],
                    "means": f"{c['a_mean']:.2f}, {c['b_mean']:.2f}",
                    "diff [95%]": stats.format_interval(c["diff"], c["ci_low"], c["ci_high"]),
                    "p_improve": f"{c['p_improve']:.2f}",
                    "verdict": c["verdict"],
                }
                for c in judged
            ]
        ),  # fmt: skip
        "Plots: " + ", ".join(f"[{p.name}]({p.name})" for p in plots),
        "",
        f"Wall time: {wall_s:.0f} s for the point-seeds run by this command.",
    ]
    data = {
        "points": [{k: p[k] for k in (*POINT_KEYS, "group", EPISODES)} for p in points],
        "claims": judged,
        "seeds": seeds,
        "quick": quick,
        "plots": [p.name for p in plots],
    }
    write_results(name, data, "\n".join(body), title="Atlas: ω × (n − m)", command=command, results_dir=out,
                  meta_extra={**split, "wall_s": wall_s})  # fmt: skip
    return data


def plot(points: list[dict[str, Any]], out: Path, name: str) -> list[Path]:
    """One PNG per env: mean episode length against ω (a line per (n, m), budget) and, on the obstacle,
    against n − m at ω = 1, each with its 95% band."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for env in sorted({p["env"] for p in points}):
        mine = [p for p in points if p["env"] == env and p["seeds"]]
        if not mine:
            continue
        axes_x = ["omega"] + (["n_minus_m"] if env == "reach_obstacle" else [])
        fig, axes = plt.subplots(1, len(axes_x), figsize=(5.5 * len(axes_x), 4), squeeze=False)
        for ax, x in zip(axes[0], axes_x, strict=True):
            lines: dict[str, list[dict[str, Any]]] = {}
            for p in mine:
                key = f"({p['n']},{p['m']})" if x == "omega" else f"ω={p['omega']:g}"
                lines.setdefault(f"{key} {p['budget']} budget", []).append(p)
            for label, pts in sorted(lines.items()):
                pts.sort(key=lambda p: p["omega"] if x == "omega" else p["n"] - p["m"])
                xs = [p["omega"] if x == "omega" else p["n"] - p["m"] for p in pts]
                ys = [p["mean_len"] for p in pts]
                (ln,) = ax.plot(xs, ys, "o-", label=label)
                if all(p["ci_low"] is not None for p in pts):
                    ax.fill_between(xs, [p["ci_low"] for p in pts], [p["ci_high"] for p in pts],
                                    color=ln.get_color(), alpha=0.2)  # fmt: skip
            if x == "omega":
                ax.set_xscale("symlog", linthresh=0.1)
            ax.set_xlabel(
                "ω (weight of the conditioning loss)" if x == "omega" else "n − m (free latent dims)"
            )
            ax.set_ylabel("avg episode length (steps)")
            ax.set_title(f"{env}: mean over seeds, 95% band")
            ax.legend(fontsize=7)
        fig.tight_layout()
        path = out / f"{name}_{env}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
