"""`april reproduce --atlas`: the smoke atlas (2 points × 2 seeds, smoke budget) writes its files and
its runs as a sweep group whose sensitivity view reads the same figures."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from april import stats
from april.reproduce import atlas
from april.reproduce.rows import ATLAS, ATLAS_CLAIMS, row_config
from april.splits import TEST_SEED
from server.reproduce_store import ReproduceStore
from server.settings import Settings

TINY = {"env.max_steps": 15, "explore.episodes": 3, "explore.perception_episodes": 1, "budget.eval_episodes": 3,
        "budget.iterations": 2, "budget.eval_every_episodes": 3}  # fmt: skip


def test_the_atlas_points_are_the_issues() -> None:
    reach = sorted(r.omega for r in ATLAS if r.table == 4)
    assert reach == [0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0] and all(
        (r.n, r.m) == (6, 6) for r in ATLAS if r.table == 4
    )
    obstacle = {(r.n - r.m, r.omega) for r in ATLAS if r.table == 5}
    assert obstacle == {(0, 1.0), (2, 1.0), (4, 1.0), (6, 1.0), (2, 0.25), (2, 4.0)}
    for r in ATLAS:
        cfg = row_config(r, 0, quick=False)
        assert (cfg.budget.eval_seed, cfg.env.name.value) == (TEST_SEED, r.env)  # the committed figures: test
        if r.table == 5:  # every obstacle point at the latent budget: n − m = 0 is the budget-matched (6,6)
            assert cfg.budget.sim_per_iter > 0
    assert {len(ATLAS_CLAIMS[t]) for t in (4, 5)} == {3}


@pytest.mark.timeout(900)
def test_a_smoke_atlas_writes_its_files_and_sweep_groups(tmp_path: Path) -> None:
    from tests.support.server import ThreadServer, free_port

    torch.set_num_threads(1)
    db, arts = tmp_path / "e.db", tmp_path / "arts"
    with ReproduceStore(db, arts) as store:
        data = atlas.main(quick=True, seeds=2, store=store, results_dir=tmp_path, extra=TINY, command="t",
                          state_dir=tmp_path / "state")  # fmt: skip
    for ext in ("json", "md", "csv"):
        assert (tmp_path / f"atlas_quick.{ext}").is_file()
    assert (tmp_path / "atlas_quick_reach.png").read_bytes()[:4] == b"\x89PNG"
    on_disk = json.loads((tmp_path / "atlas_quick.json").read_text())
    assert on_disk["meta"]["split"] == "test" and on_disk["meta"]["wall_s"] > 0 and on_disk["meta"]["machine"]
    points = on_disk["points"]
    assert len(points) == 2 and {p["omega"] for p in points} == {0.5, 1.0}
    for p in points:
        assert {"env", "n", "m", "omega", "seeds", "mean_len", "ci_low", "ci_high", "success"} <= set(p)
        assert p["seeds"] == 2 and p["ci_low"] <= p["mean_len"] <= p["ci_high"]
    with (tmp_path / "atlas_quick.csv").open() as fh:
        assert len(list(csv.DictReader(fh))) == 2
    (claim,) = data["claims"]
    assert set(claim) >= {"diff", "ci_low", "ci_high", "method", "verdict"}
    assert claim["method"] == stats.CLAIM_METHOD and claim["verdict"] == stats.TOO_FEW  # 2 seeds: no verdict
    # the same runs as a sweep group: the sensitivity view reads the file's means and intervals
    settings = Settings(database_url=f"sqlite:///{db}", artifacts_dir=arts, port=free_port(), viewer=False,
                        dispatcher=False, web_dist=tmp_path / "no-web")  # fmt: skip
    group = atlas.group(6, True)
    with ThreadServer(settings) as live:
        runs = live.client.get("/api/runs", params={"group": group, "limit": 100}).json()["data"]
        view = live.client.get(
            f"/api/sweeps/{group}/sensitivity", params={"metric": "final/avg_len", "x": "omega"}
        )
        compared = live.client.get("/api/compare", params={"group": group}).json()
    # the Compare page's claims are the file's: one code path (april.reproduce.report.claims)
    (page_claim,) = compared["claims"]
    keys = ("claim", "method", "verdict", "seeds")
    assert {k: page_claim[k] for k in keys} == {k: claim[k] for k in keys}
    assert (page_claim["diff"], page_claim["ci_low"], page_claim["ci_high"]) == pytest.approx(
        (claim["diff"], claim["ci_low"], claim["ci_high"])
    )
    assert len(runs) == 4 and all(r["status"] == "succeeded" for r in runs)
    # every run carries the same final metrics, a row that reuses the base run's policy too (the
    # Compare page's columns are not blank for it)
    assert all(set(r["final"]) == set(runs[0]["final"]) >= {"final/avg_len", "final/std_len"} for r in runs)
    (line,) = view.json()["lines"]
    by_x = {pt["x"]: pt for pt in line["points"]}
    for p in points:
        pt = by_x[p["omega"]]
        assert pt["count"] == 2 and pt["mean"] == pytest.approx(p["mean_len"])
        assert (pt["ci_low"], pt["ci_high"]) == pytest.approx((p["ci_low"], p["ci_high"]))
    # resumable: the same command with the same --state runs nothing again
    again = atlas.main(
        quick=True, seeds=2, results_dir=tmp_path / "again", extra=TINY, state_dir=tmp_path / "state"
    )
    assert [p["mean_len"] for p in again["points"]] == [p["mean_len"] for p in points]
