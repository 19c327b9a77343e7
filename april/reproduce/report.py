"""The results of a table: rows summarised over seeds (:mod:`april.stats`), the paper's claims
judged on them, the targets, and ``results/table{2,3}.csv`` / ``.json`` / ``.md``."""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from april import stats
from april.metrics import FINAL_LEN, FINAL_ORACLE_LEN, FINAL_SIM_EPISODES, FINAL_SUCCESS, FINAL_WALL_S
from april.reproduce import rows as _rows
from april.reproduce.rows import ATLAS_CLAIMS, CLAIMS, Row, RowId, row_config, table_name, table_rows
from april.results import RESULTS_DIR, markdown_table, write_results
from april.splits import split_meta

COLUMNS = [
    "env",
    "input",
    "n",
    "m",
    "omega",
    "budget",
    "seeds",
    "mean_len",
    "std_len",
    "ci_low",
    "ci_high",
    "success",
    "sim_episodes",
    "renders",
    "wall_s",
    "paper",
    "ratio",
    "oracle_len",
    "per_seed",
]

EPISODES = "episode_lengths"  # per (row, seed): the test episodes' lengths, in reset order


def summarise(row: Row, finals: list[dict[str, Any]]) -> dict[str, Any]:
    """One result row: the seeds' figures summarised by :mod:`april.stats` (rows not run yet: NaN)."""
    if not finals:  # not run yet
        finals = [
            {
                FINAL_LEN: math.nan,
                FINAL_SUCCESS: math.nan,
                FINAL_SIM_EPISODES: math.nan,
                FINAL_WALL_S: math.nan,
            }
        ]
        empty = True
    else:
        empty = False
    lens = np.array([f[FINAL_LEN] for f in finals])
    episodes = [list(f.get(EPISODES) or []) for f in finals]
    summary = stats.summarise(lens, episodes if all(episodes) else None)
    mean = float(np.mean(lens)) if empty else summary.mean
    return {
        "env": row.env,
        "input": row.input,
        "n": row.n,
        "m": row.m,
        "omega": row.omega,
        "budget": row.budget_name,
        "seeds": 0 if empty else len(finals),
        "mean_len": mean,
        "std_len": None if empty else summary.std,
        "ci_low": None if empty else summary.ci_low,
        "ci_high": None if empty else summary.ci_high,
        "success": float(np.mean([f[FINAL_SUCCESS] for f in finals])),
        "sim_episodes": float(np.mean([f[FINAL_SIM_EPISODES] for f in finals])),
        "renders": float(np.mean([f.get("renders", 0) for f in finals])),
        "wall_s": float(np.mean([f[FINAL_WALL_S] for f in finals])),
        "paper": row.paper,
        "ratio": mean / row.paper if not math.isnan(row.paper) else None,
        "oracle_len": float(np.mean([f.get(FINAL_ORACLE_LEN, math.nan) for f in finals])),
        "per_seed": " ".join(f"{v:.2f}" for v in lens),
        EPISODES: [] if empty else episodes,
    }


def _row_name(rid: RowId) -> str:
    """A row in a claim's text: ``gt``, ``gt+perceived``, ``(8,6) ω=1.0``, ``(6,6) ω=1.0 [latent budget]``."""
    inp, n, m, omega, budget = rid
    name = inp if inp != "perceived" else f"({n},{m}) ω={omega}"
    return name + (f" [{budget} budget]" if budget else "")


def claim_text(a_id: RowId, b_id: RowId) -> str:
    """A claim's text, "A < B" in row names: how the tables, ``april bench claims`` and the results
    summary name it."""
    return f"{_row_name(a_id)} < {_row_name(b_id)}"


def claims(table: int, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each ordering of the paper's table (:data:`CLAIMS`) judged on our rows (:func:`april.stats.compare_claim`):
    ``claim``, ``diff`` (A − B, steps), ``ci_low``, ``ci_high`` (the paired t-interval over seeds),
    ``method``, ``verdict`` (``too few seeds`` under :data:`april.stats.MIN_CLAIM_SEEDS`), ``p_improve``,
    with the two rows' means. A claim whose rows have not run on the same seeds yet is left out."""
    out = []
    for a_id, b_id in {**CLAIMS, **ATLAS_CLAIMS}.get(table, ()):
        a, b = _find_row(rows, a_id), _find_row(rows, b_id)
        if a is None or b is None or not a["seeds"] or a["seeds"] != b["seeds"]:
            continue
        text = claim_text(a_id, b_id)
        c = stats.compare_claim(
            text, _per_seed(a), _per_seed(b), a.get(EPISODES) or None, b.get(EPISODES) or None
        )
        paper = [a["paper"], b["paper"]]
        out.append({**c.as_dict(), "a_mean": a["mean_len"], "b_mean": b["mean_len"],
                    "paper": None if any(math.isnan(p) for p in paper) else paper})  # fmt: skip
    return out


def _per_seed(row: dict[str, Any]) -> list[float]:
    """The seeds' figures of a result row: from its episodes when it has them, else ``per_seed``."""
    eps = row.get(EPISODES) or []
    if eps and all(eps):
        return [float(np.mean(e)) for e in eps]
    return [float(v) for v in str(row["per_seed"]).split()]


def _find_row(rows: list[dict[str, Any]], rid: RowId) -> dict[str, Any] | None:
    inp, n, m, omega, budget = rid
    want = budget or Row(0, "", inp, n, m, omega, 0.0).budget_name
    key = (inp, n, m, omega, want)
    return next(
        (r for r in rows if (r["input"], r["n"], r["m"], r["omega"], r.get("budget", want)) == key), None
    )


def _find(
    rows: list[dict[str, Any]], inp: str, n: int | None, m: int | None, omega: float | None
) -> dict[str, Any]:
    return next(r for r in rows if (r["input"], r["n"], r["m"], r["omega"]) == (inp, n, m, omega))


def targets(
    table: int,
    rows: list[dict[str, Any]],
    total_s: float,
    seeds: int,
    judged: list[dict[str, Any]] | None = None,
    kept: int = 0,
) -> list[str]:
    """The issue's targets, each as a `- [x]`/`- [ ]` line with its gap; an ordering is met when
    every claim of it (``judged``, :func:`claims`) holds, not when the means are in order.
    ``kept``: seeds taken from ``--state``, which ``total_s`` did not run (no time target on them)."""

    def line(ok: bool, text: str) -> str:
        return f"- [{'x' if ok else ' '}] {text}"

    judged = claims(table, rows) if judged is None else judged
    verdicts = {c["claim"]: c["verdict"] for c in judged}

    def ordering(names: list[str]) -> tuple[bool, str]:
        got = [verdicts.get(n, "not run") for n in names]
        return all(v == stats.HOLDS for v in got), "; ".join(
            f"{n}: {v}" for n, v in zip(names, got, strict=True)
        )

    out: list[str] = []
    ran = f"the {seeds - kept} seed(s) run ({kept} kept from --state)"  # the seeds total_s timed
    if table == 2:
        w1, w05, w0 = (
            _find(rows, "perceived", 6, 6, 1.0),
            _find(rows, "perceived", 6, 6, 0.5),
            _find(rows, "perceived", 6, 0, 0.0),
        )
        for r in (w1, w05):
            out.append(
                line(
                    r["mean_len"] <= r["paper"],
                    f"perceived ω={r['omega']}: {r['mean_len']:.2f} ≤ paper "
                    f"{r['paper']:.2f} (gap {r['mean_len'] - r['paper']:+.2f})",
                )
            )
        out.append(
            line(
                w1["mean_len"] <= 6.0,
                f"perceived ω=1.0: {w1['mean_len']:.2f} ≤ our goal 6 (gap {w1['mean_len'] - 6.0:+.2f})",
            )
        )
        ok, said = ordering(["(6,6) ω=1.0 < (6,6) ω=0.5", "(6,6) ω=0.5 < (6,0) ω=0.0"])
        out.append(
            line(
                ok,
                f"ordering ω=1.0 < ω=0.5 < ω=0.0 (means {w1['mean_len']:.2f}, {w05['mean_len']:.2f}, "
                f"{w0['mean_len']:.2f}) — {said}",
            )
        )
        minutes = total_s / 60
        if kept:
            out.append(f"- wall time {minutes:.1f} min for {ran}")
        else:
            note = "" if seeds == 3 else f" (measured with --seeds {seeds}; the target is for --seeds 3)"
            out.append(line(seeds == 3 and minutes <= 60, f"wall time {minutes:.1f} min ≤ 60 min{note}"))
    else:
        a, b, c = (
            _find(rows, "perceived", 8, 6, 1.0),
            _find_row(rows, ("perceived", 6, 6, 1.0, "latent")) or _find(rows, "perceived", 6, 6, 1.0),
            _find(rows, "perceived", 16, 0, 0.0),
        )
        ok, said = ordering(["(8,6) ω=1.0 < (6,6) ω=1.0 [latent budget]", "(6,6) ω=1.0 < (16,0) ω=0.0"])
        out.append(
            line(
                ok,
                f"ordering (8,6) < (6,6) < (16,0), (8,6) against (6,6) at its budget (means "
                f"{a['mean_len']:.2f}, {b['mean_len']:.2f}, {c['mean_len']:.2f}) — {said}",
            )
        )
        gain = 1.0 - a["mean_len"] / b["mean_len"] if b["mean_len"] else math.nan
        out.append(
            line(
                gain >= 0.2,
                f"(8,6) at least 20% better than (6,6) at the same budget: {100 * gain:.0f}% (paper ≈ 27%)",
            )
        )
        out.append(f"- wall time {total_s / 60:.1f} min for {ran if kept else f'{seeds} seed(s)'}")
    return out


def write_table(
    table: int,
    rows: list[dict[str, Any]],
    total_s: float,
    seeds: int,
    quick: bool,
    results_dir: Path | None = None,
    command: str | None = None,
    *,
    tag: str = "",
    extra: dict[str, Any] | None = None,
    kept_seeds: list[int] | None = None,
) -> tuple[Path, Path, Path]:
    """results/table{N}.csv, .json and .md (``table{N}_<tag>`` for a variant, ``_quick`` for --quick)."""
    out = Path(results_dir or RESULTS_DIR)
    out.mkdir(parents=True, exist_ok=True)
    name = table_name(table, quick, tag)  # a smoke run or a variant never overwrites a result
    csv_path = out / f"{name}.csv"
    with csv_path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in COLUMNS})
    env = "reach" if table == 2 else "reach_obstacle"
    done = sum(r["seeds"] for r in rows)
    judged = claims(table, rows)
    first = row_config(table_rows(table)[0], 0, quick, extra).budget
    split = split_meta(first.eval_seed, first.eval_episodes)
    overrides = ", ".join(f"`{k}={json.dumps(v)}`" for k, v in (extra or {}).items())
    body = [
        *(
            [f"**Variant `{tag}`** of the paper's protocol (`april reproduce --tag {tag}`).", ""]
            if tag
            else []
        ),
        *([f"Overrides on every row: {overrides}.", ""] if overrides else []),
        *(
            [f"**INCOMPLETE**: {done} of {len(rows) * seeds} row-seeds done when this was written.", ""]
            if done < len(rows) * seeds
            else []
        ),
        f"Average episode length on `{env}` (actions to success, 50 on failure; lower is better) over "
        f"the **{split['split']}** resets {_seed_range(split['eval_seeds'])}, {seeds} seed(s): each cell is "
        "the mean over seeds `[95% interval]` (a bootstrap over seeds × test episodes, `april.stats`; "
        "none with one seed), `std` the sample std of the seeds' figures (ddof = 1, blank with one seed)"
        f"{' — QUICK smoke budget, not a result' if quick else ''}. Validation resets (tuning, "
        f"monitoring): {_seed_range(split['validation_seeds'])}.",
        "",
        markdown_table(
            [
                {
                    **r,
                    "mean_len [ci_low, ci_high]": stats.format_interval(
                        r["mean_len"], r["ci_low"], r["ci_high"]
                    ),
                    "std_len": "" if r["std_len"] is None else f"{r['std_len']:.2f}",
                }
                for r in rows
            ],
            [
                "env",
                "input",
                "n",
                "m",
                "omega",
                "budget",
                "mean_len [ci_low, ci_high]",
                "std_len",
                "success",
                "paper",
                "ratio",
                "sim_episodes",
                "renders",
                "wall_s",
                "oracle_len",
                "per_seed",
            ],
        ),
        "## Claims",
        "",
        "Each ordering of the paper's table, judged on the paired difference A − B (seed s of A against "
        f"seed s of B), its 95% interval over seeds ({stats.CLAIM_METHOD}: a Student-t interval over the "
        "seeds' mean differences, `april.stats`) and P(A beats B) over pairs of seeds: **holds** (the "
        "interval lies below 0), **reversed** (above 0), **not resolved** (it spans 0), **too few seeds** "
        f"(fewer than {stats.MIN_CLAIM_SEEDS}: no verdict).",
        "",
        markdown_table(
            [
                {
                    "claim": c["claim"],
                    "paper": f"{c['paper'][0]:.2f} < {c['paper'][1]:.2f}",
                    "ours (means)": f"{c['a_mean']:.2f}, {c['b_mean']:.2f}",
                    "diff [ci_low, ci_high]": stats.format_interval(c["diff"], c["ci_low"], c["ci_high"]),
                    "p_improve": f"{c['p_improve']:.2f}",
                    "verdict": c["verdict"],
                }
                for c in judged
            ]
        ),
        "## Targets",
        "",
        *targets(table, rows, total_s, seeds, judged, kept=len(kept_seeds or [])),
        "",
        "## How the rows were made",
        "",
        (_rows.__doc__ or "")
        .split("\n\n", 1)[-1]
        .removeprefix("Rows are the table in ``shared/DESIGN.md``. "),
        "",
        f"Total wall time: {total_s:.0f} s"
        + (
            f" for the seeds run by this command; seeds {', '.join(map(str, kept_seeds))} were kept from an "
            "earlier one (`--state`)"
            if kept_seeds
            else ""
        )
        + ". `sim_episodes` counts training episodes in the simulator "
        "(exploration included, evaluation not); `renders` counts every rendered frame (goal re-renders "
        "for perception data included). 1-minute load average when the table was written: "
        f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (the machine is shared; wall times "
        "grow with it).",
    ]
    jpath, mpath = write_results(
        name,
        {
            "rows": rows,
            "claims": judged,
            "total_s": total_s,
            "seeds": seeds,
            "quick": quick,
            "tag": tag,
            "overrides": extra or {},
            "kept_seeds": list(kept_seeds or []),
        },
        "\n".join(body),
        title=f"Table {table}: {env}",
        command=command,
        results_dir=out,
        meta_extra=split,
    )
    return csv_path, jpath, mpath


def _seed_range(r: dict[str, int]) -> str:
    return f"{r['first']}-{r['first'] + r['count'] - 1}"
