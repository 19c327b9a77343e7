"""`april bench fresh`: do the policies hold on resets nothing was tuned or tested on?

The s̄ policy of Table 2's base run (``reach``, (6,6) ω = 1, the ``april reproduce`` row config) is
trained for each seed, then evaluated on :data:`april.splits.FRESH_EPISODES` resets from
:data:`april.splits.FRESH_SEED` (in no split: neither training, validation nor test) three ways:
``gt`` (acting on s̄), ``perceived`` (render → encode → act, the run's own auto-encoder) and the
scripted straight-line ``oracle`` on s̄; beside it, the same three on the 100 test resets. Each cell
is the mean over seeds with its 95% interval (:func:`april.stats.summarise`, seeds × resets).

Writes ``results/fresh.json`` and ``.md`` (``fresh_quick.*`` with ``--quick``: one seed, the
reproduce smoke budget, 30 fresh resets). Keys: ``rows[]`` with ``policy``, ``resets`` (``fresh``
or ``test``), ``first_seed``, ``episodes``, ``seeds``, ``mean_len``, ``ci_low``, ``ci_high``,
``success``, ``per_seed``; ``claims[]`` (``claim``, ``diff``, ``ci_low``, ``ci_high``, ``method``,
``verdict``, ``seeds``, ``p_improve``): ``gt < perceived`` on each range, gt's and perceived's
excess over the oracle ``fresh < test``, and the oracle's own ``fresh < test`` (how much harder one
range is). Each row also holds ``lengths`` (seeds × episodes), so a claim can be judged again.
Five seeds (0-4), so that its claims get a verdict (:data:`april.stats.MIN_CLAIM_SEEDS`).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import typer

from april import stats
from april.results import markdown_table, write_results
from april.splits import FRESH_EPISODES, FRESH_SEED, TEST_EPISODES, TEST_SEED

POLICIES = ("gt", "perceived", "oracle")
QUICK_EPISODES = 30


def _seed_job(seed: int, quick: bool, threads: int) -> dict[str, dict[str, list[float]]]:
    """One seed: train the base run, then every policy on the fresh and the test resets (lengths)."""
    import torch

    from april.envs import make
    from april.evaluate import evaluate, oracle_policy
    from april.metrics import NullSink
    from april.perception import ARTIFACT_MODEL, PerceptionModel
    from april.pipeline import load_policy, run
    from april.reproduce.rows import row_config, table_rows
    from april.variants import PerceivedObserver

    torch.set_num_threads(threads)
    row = next(r for r in table_rows(2) if r.input == "perceived" and r.m == 6 and r.omega == 1.0)
    cfg = row_config(row, seed, quick).model_copy(update={"threads": threads})
    fresh_n = QUICK_EPISODES if quick else FRESH_EPISODES
    ranges = {"fresh": (FRESH_SEED, fresh_n), "test": (TEST_SEED, cfg.budget.eval_episodes)}
    out: dict[str, dict[str, list[float]]] = {}
    with tempfile.TemporaryDirectory(prefix="april-fresh-") as tmp:
        run(cfg, NullSink(), Path(tmp), resume=False)
        policy = load_policy(Path(tmp) / "policy.pt").policy(deterministic=cfg.budget.eval_deterministic)
        observe = PerceivedObserver(PerceptionModel.load(Path(tmp) / ARTIFACT_MODEL), with_gt=False)
        plain, rendered = make(cfg.env, render=False), make(cfg.env, render=True)
        try:
            for name, (first, n) in ranges.items():
                gt = evaluate(plain, policy, n, first)
                oracle = evaluate(plain, oracle_policy, n, first)
                perceived = evaluate(rendered, policy, n, first, observe)
                out[name] = {
                    "gt": gt.lengths.tolist(), "perceived": perceived.lengths.tolist(),
                    "oracle": oracle.lengths.tolist(),
                    "success": [float(gt.success_rate), float(perceived.success_rate), float(oracle.success_rate)],
                }  # fmt: skip
        finally:
            plain.close()
            rendered.close()
    return out


def summarise_seeds(by_seed: list[dict[str, dict[str, list[float]]]]) -> tuple[list[dict], list[dict]]:
    """The rows (a policy on a reset range, over the seeds) and the claims of the per-seed results
    :func:`_seed_job` returns: ``gt < perceived`` on each range (paired by seed and reset), gt's and
    perceived's excess over the oracle ``fresh < test`` and the oracle's own ``fresh < test`` (paired by
    seed; the ranges' resets differ, so their per-seed means)."""
    rows: list[dict[str, Any]] = []
    mats: dict[tuple[str, str], np.ndarray] = {}
    for resets in ("fresh", "test"):
        for i, policy in enumerate(POLICIES):
            mat = np.array([s[resets][policy] for s in by_seed], dtype=float)
            mats[(policy, resets)] = mat
            summ = stats.summarise(mat.mean(axis=1), mat)
            rows.append(
                {
                    "policy": policy, "resets": resets,
                    "first_seed": FRESH_SEED if resets == "fresh" else TEST_SEED, "episodes": int(mat.shape[1]),
                    "seeds": len(by_seed), "mean_len": summ.mean, "ci_low": summ.ci_low, "ci_high": summ.ci_high,
                    "success": float(np.mean([s[resets]["success"][i] for s in by_seed])),
                    "per_seed": [round(float(v), 3) for v in mat.mean(axis=1)],
                    "lengths": mat.tolist(),
                }
            )  # fmt: skip
    claims = []
    for resets in ("fresh", "test"):
        a, b = mats[("gt", resets)], mats[("perceived", resets)]
        claims.append(
            stats.compare_claim(f"gt < perceived ({resets} resets)", a.mean(axis=1), b.mean(axis=1), a, b)
        )
    # The ranges differ in how far the goals lie (the oracle's length says by how much), so a policy's
    # own fresh − test difference mixes that in; its excess over the oracle on the same resets does not.
    excess = {k: (mats[k] - mats[("oracle", k[1])]).mean(axis=1) for k in mats if k[0] != "oracle"}
    for policy in POLICIES[:2]:
        a, b = excess[(policy, "fresh")], excess[(policy, "test")]
        claims.append(stats.compare_claim(f"{policy} − oracle: fresh < test", a, b))
    a, b = mats[("oracle", "fresh")], mats[("oracle", "test")]
    claims.append(
        stats.compare_claim(
            "oracle: fresh < test (the resets' own difficulty)", a.mean(axis=1), b.mean(axis=1)
        )
    )
    return rows, [c.as_dict() for c in claims]


def run(quick: bool = False) -> dict[str, Any]:
    seeds = [0] if quick else list(range(stats.MIN_CLAIM_SEEDS))
    jobs = min(2, len(seeds), os.cpu_count() or 1)
    threads = max(1, (os.cpu_count() or 1) // jobs)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
        by_seed = list(pool.map(_seed_job, seeds, [quick] * len(seeds), [threads] * len(seeds)))
    wall = time.perf_counter() - t0
    rows, claims = summarise_seeds(by_seed)
    table = [
        {
            "policy": r["policy"], "resets": f"{r['resets']} ({r['first_seed']}-{r['first_seed'] + r['episodes'] - 1})",
            "mean_len [95%]": stats.format_interval(r["mean_len"], r["ci_low"], r["ci_high"]),
            "success": f"{r['success']:.1%}", "per seed": " ".join(f"{v:.2f}" for v in r["per_seed"]),
        }
        for r in rows
    ]  # fmt: skip
    claim_table = [
        {
            "claim": c["claim"], "diff A − B [95%, paired t over seeds]": stats.format_interval(
                c["diff"], c["ci_low"], c["ci_high"]), "verdict": c["verdict"], "seeds": c["seeds"],
        }
        for c in claims
    ]  # fmt: skip
    body = (
        "Table 2's s̄ policy ((6,6) ω = 1 base run on `reach`, the `april reproduce` row config) per seed "
        f"({', '.join(map(str, seeds))}), on resets in no split (fresh, from {FRESH_SEED}) beside the test "
        f"resets ({TEST_SEED}-{TEST_SEED + TEST_EPISODES - 1}): `gt` acts on s̄, `perceived` on the run's own "
        "encoding of the rendered frame, `oracle` is the scripted straight line on s̄. Each cell: mean over "
        "seeds [95% interval over seeds × resets, `april.stats`; none with one seed]. Lower is better; 50 on "
        f"failure. Wall time {wall:.0f} s, {jobs} seed(s) at a time, {threads} thread(s) each"
        f"{' — QUICK smoke budget, not a result' if quick else ''}.\n\n"
        + markdown_table(table)
        + "\n\nClaims, each A − B paired by seed (the verdict's interval is a paired t over the seeds, "
        f"`april.stats.compare_claim`; fewer than {stats.MIN_CLAIM_SEEDS} seeds get no verdict). "
        'A policy\'s "− oracle: fresh < test" compares its excess over the scripted straight line on each range '
        "(the ranges' goals lie at different distances: the oracle's own fresh − test says how far); reversed "
        "would be a generalisation gap, a policy further from the oracle on resets nothing chose.\n\n"
        + markdown_table(claim_table)
    )
    data = {"rows": rows, "claims": claims, "seeds": seeds, "quick": quick, "wall_s": wall,
            "fresh_seeds": {"first": FRESH_SEED, "count": rows[0]["episodes"]}}  # fmt: skip
    import torch  # noqa: F401  (so that the results' machine line names the torch build)

    write_results(
        "fresh_quick" if quick else "fresh",
        data,
        body,
        title="Fresh resets: gt and perceived ω=1 beside the oracle",
    )
    typer.echo(body)
    return data
