"""`april bench fresh`'s figures from per-seed results: rows over seeds, claims paired by seed."""

from __future__ import annotations

import numpy as np

from april import stats
from april.bench.fresh import summarise_seeds


def _seeds(n_seeds: int, perceived_extra: float, fresh_shift: float) -> list[dict]:
    rng = np.random.default_rng(7)
    out = []
    for _ in range(n_seeds):
        seed_off = 0.3 * rng.standard_normal()
        by = {}
        for resets, n, shift in (("fresh", 30, fresh_shift), ("test", 10, 0.0)):
            base = 3.0 + seed_off + shift + 0.5 * rng.standard_normal(n)
            by[resets] = {
                "gt": base.tolist(), "perceived": (base + perceived_extra + 0.05 * rng.standard_normal(n)).tolist(),
                "oracle": (base - 0.5).tolist(), "success": [1.0, 0.9, 1.0],
            }  # fmt: skip
        out.append(by)
    return out


def test_rows_hold_every_policy_on_both_ranges_and_claims_find_a_known_gap():
    rows, claims = summarise_seeds(_seeds(5, perceived_extra=1.0, fresh_shift=2.0))
    assert [(r["policy"], r["resets"], r["episodes"]) for r in rows] == [
        (p, r, n) for r, n in (("fresh", 30), ("test", 10)) for p in ("gt", "perceived", "oracle")
    ]
    assert all(r["seeds"] == 5 and r["ci_low"] < r["mean_len"] < r["ci_high"] for r in rows)
    by = {c["claim"]: c for c in claims}
    # perceived is 1 step worse on every reset: gt < perceived holds on both ranges, diff ≈ −1
    for resets in ("fresh", "test"):
        c = by[f"gt < perceived ({resets} resets)"]
        assert c["verdict"] == "holds" and abs(c["diff"] + 1.0) < 0.1 and c["method"] == stats.CLAIM_METHOD
    # the fresh resets are 2 steps longer for every policy, the oracle too: that is the resets'
    # difficulty (reversed for the oracle), not a gap of the policies over it (not resolved)
    oracle = by["oracle: fresh < test (the resets' own difficulty)"]
    assert oracle["verdict"] == "reversed" and oracle["ci_low"] > 1.0
    for policy in ("gt", "perceived"):
        c = by[f"{policy} − oracle: fresh < test"]
        assert c["verdict"] == "not resolved" and abs(c["diff"]) < 0.3
    assert np.array(rows[0]["lengths"]).shape == (5, 30)


def test_a_policy_that_falls_behind_the_oracle_on_fresh_resets_is_a_gap():
    by_seed = _seeds(5, perceived_extra=0.0, fresh_shift=0.0)
    for s in by_seed:
        s["fresh"]["perceived"] = [v + 1.5 for v in s["fresh"]["perceived"]]
    _, claims = summarise_seeds(by_seed)
    by = {c["claim"]: c for c in claims}
    assert by["perceived − oracle: fresh < test"]["verdict"] == "reversed"
    assert by["gt − oracle: fresh < test"]["verdict"] == "not resolved"


def test_no_gap_is_not_resolved_and_few_seeds_get_no_verdict():
    _, claims = summarise_seeds(_seeds(5, perceived_extra=0.0, fresh_shift=0.0))
    assert {c["claim"]: c["verdict"] for c in claims}["gt − oracle: fresh < test"] == "not resolved"
    _, few = summarise_seeds(_seeds(3, perceived_extra=1.0, fresh_shift=2.0))
    assert {c["verdict"] for c in few} == {"too few seeds"}
