"""`april bench claims`: the intervals a claim could be judged by, side by side, on the committed
tables' per-seed data and on simulated seeds × resets of known mean → ``results/claim_methods.*``.

Per claim of ``results/table{2,3}.json`` (each (row, seed)'s test episodes, ``episode_lengths``):
the crossed bootstrap (seeds × resets, the rows' interval and the claims' before issue 34), the
hierarchical bootstrap (seeds, then resets within each drawn seed), the paired t over per-seed mean
differences (the verdicts' rule, :data:`april.stats.CLAIM_METHOD`), and rliable's stratified
bootstrap as the reference (one task: the seeds' mean differences; and each reset a task), each with
the verdict it would give. Then each method's coverage of a known difference on a simulated two-level
design (seed offsets, reset offsets shared by A and B, episode noise) at 3, 5 and 10 seeds.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import typer

from april import stats
from april.reproduce.report import EPISODES, _find_row, _per_seed, claim_text
from april.reproduce.rows import CLAIMS
from april.results import RESULTS_DIR, markdown_table, write_results

METHODS = ("crossed", "hierarchical", "paired_t", "stratified", "stratified_resets")
LABELS = {
    "crossed": "crossed bootstrap (seeds × resets)",
    "hierarchical": "hierarchical bootstrap (seeds, then resets)",
    "paired_t": "paired t over seeds (verdicts)",
    "stratified": "rliable stratified, 1 task (seeds)",
    "stratified_resets": "rliable stratified, resets as tasks",
}
# the simulated design (tests/test_stats.py uses the same shape): sd of seed offsets, shared reset
# offsets, episode noise; the difference of A and B's means
SIM = {"seed_sd": 1.5, "reset_sd": 2.0, "noise_sd": 3.0, "diff": 0.8, "resets": 50}


def table_claims(results_dir: Path, table: int) -> list[dict[str, Any]]:
    """Every claim of a committed table, each method's interval of A − B and its verdict."""
    path = results_dir / f"table{table}.json"
    if not path.exists():
        return []
    rows = json.loads(path.read_text())["rows"]
    out = []
    for a_id, b_id in CLAIMS.get(table, ()):
        a, b = _find_row(rows, a_id), _find_row(rows, b_id)
        if a is None or b is None or not a["seeds"] or a["seeds"] != b["seeds"]:
            continue
        va, vb = _per_seed(a), _per_seed(b)
        cis = stats.claim_intervals(va, vb, a.get(EPISODES) or None, b.get(EPISODES) or None)
        d = np.asarray(va) - np.asarray(vb)
        out.append(
            {
                "table": table,
                "claim": claim_text(a_id, b_id),
                "seeds": len(va),
                "diff": float(d.mean()),
                "per_seed_diff": [round(float(x), 4) for x in d],
                "intervals": {k: None if v is None else list(v) for k, v in cis.items()},
                "verdicts": {k: stats.verdict(v) for k, v in cis.items()},
                "widths": {k: None if v is None else v[1] - v[0] for k, v in cis.items()},
            }
        )
    return out


def coverage(seeds: int, repeats: int, n_resamples: int, rng: np.random.Generator) -> dict[str, float]:
    """Each method's share of ``repeats`` simulated designs whose 95% interval covers the true
    difference (:data:`SIM`)."""
    e = SIM["resets"]
    reset = rng.normal(0, SIM["reset_sd"], size=(repeats, 1, e))

    def side(mean: float) -> np.ndarray:
        return (
            mean + rng.normal(0, SIM["seed_sd"], (repeats, seeds, 1)) + reset
            + rng.normal(0, SIM["noise_sd"], (repeats, seeds, e))
        )  # fmt: skip

    a, b = side(10.0 + SIM["diff"]), side(10.0)
    hits = dict.fromkeys(METHODS, 0)
    for ra, rb in zip(a, b, strict=True):
        cis = stats.claim_intervals(ra.mean(1), rb.mean(1), ra, rb, n_resamples=n_resamples)
        for k, ci in cis.items():
            hits[k] += ci is not None and ci[0] <= SIM["diff"] <= ci[1]
    return {k: v / repeats for k, v in hits.items()}


def run(quick: bool = False, results_dir: Path | None = None) -> dict[str, Any]:
    out_dir = Path(results_dir or RESULTS_DIR)
    judged = [c for t in (2, 3) for c in table_claims(RESULTS_DIR, t)]
    repeats, n_res = (40, 200) if quick else (300, 1000)
    rng = np.random.default_rng(34)
    cov = {str(s): coverage(s, repeats, n_res, rng) for s in (3, 5, 10)}
    rows = [
        {
            "claim": f"T{c['table']}: {c['claim']}",
            "seeds": c["seeds"],
            "diff": f"{c['diff']:+.3f}",
            **{LABELS[k]: _cell(c, k) for k in METHODS},
        }
        for c in judged
    ]
    cov_rows = [{"seeds": s, **{LABELS[k]: f"{v:.3f}" for k, v in c.items()}} for s, c in cov.items()]
    body = "\n".join(
        [
            "Each claim of the committed tables (`results/table{2,3}.json`, each (row, seed)'s test episodes) "
            "under every interval `april.stats` can make: the 95% interval of A − B and the verdict it gives "
            "(holds / not resolved / reversed). The verdicts of the tables use "
            f"**{stats.CLAIM_METHOD}** (`april.stats.CLAIM_METHOD`).",
            "",
            markdown_table(rows),
            f"## Coverage on simulated seeds × resets ({repeats} repeats, {n_res} resamples a bootstrap)",
            "",
            f"A − B = {SIM['diff']} known; seed offsets sd {SIM['seed_sd']}, reset offsets shared by A and B "
            f"sd {SIM['reset_sd']}, episode noise sd {SIM['noise_sd']}, {SIM['resets']} resets. The share of "
            f"repeats whose 95% interval covers {SIM['diff']} (binomial sd at 0.95: "
            f"{(0.95 * 0.05 / repeats) ** 0.5:.3f}):",
            "",
            markdown_table(cov_rows),
            "" if not quick else "QUICK: a smoke size, not a result.",
        ]
    )
    data = {"claims": judged, "coverage": cov, "simulation": {**SIM, "repeats": repeats, "resamples": n_res},
            "method": stats.CLAIM_METHOD, "quick": quick}  # fmt: skip
    write_results("claim_methods_quick" if quick else "claim_methods", data, body,
                  title="Claims: intervals over seeds compared", results_dir=out_dir)  # fmt: skip
    typer.echo(body)
    return data


def _cell(c: dict[str, Any], k: str) -> str:
    ci = c["intervals"][k]
    return "–" if ci is None else f"[{ci[0]:+.3f}, {ci[1]:+.3f}] {c['verdicts'][k]}"
