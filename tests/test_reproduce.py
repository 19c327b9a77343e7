"""`april reproduce`: both tables end to end on a tiny budget, and well-formed results files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from april.reproduce import COLUMNS, ROWS, main, row_config

TINY = {"env.max_steps": 15, "explore.episodes": 3, "budget.eval_episodes": 3, "budget.iterations": 2}


def test_row_configs_follow_the_paper_rows() -> None:
    for row in ROWS:
        cfg = row_config(row, seed=1, quick=False)
        assert cfg.env.name.value == row.env and cfg.seed == 1
        if row.semantic:  # trained on s̄ (GP + HER), tested through the encoder
            assert cfg.input.value == "perceived" and (cfg.perception.n, cfg.perception.m) == (6, 6)
        else:
            assert cfg.input.value == row.input
            assert (cfg.perception.n, cfg.perception.m, cfg.perception.omega) == (row.n, row.m, row.omega)
            assert cfg.budget.sim_per_iter > 0 and cfg.budget.max_sim_episodes > 15


@pytest.mark.timeout(600)
def test_reproduce_quick_writes_both_tables(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    out = main(
        [2, 3],
        seeds=1,
        quick=True,
        extra=TINY,
        results_dir=tmp_path,
        work_dir=tmp_path / "work",
        command="april reproduce --quick (test)",
    )
    assert set(out) == {2, 3}
    for table, n_rows in ((2, 4), (3, 5)):
        with (tmp_path / f"table{table}_quick.csv").open() as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == n_rows
        assert list(rows[0]) == COLUMNS
        for r in rows:
            assert 1.0 <= float(r["mean_len"]) <= 15.0  # episodes of at most T = 15 actions
            assert 0.0 <= float(r["success"]) <= 1.0
            assert float(r["ratio"]) == pytest.approx(float(r["mean_len"]) / float(r["paper"]), rel=1e-6)
            assert r["env"] in ("reach", "reach_obstacle") and r["input"] in (
                "gt",
                "perceived",
                "gt+perceived",
            )
            assert float(r["sim_episodes"]) >= 3 and float(r["wall_s"]) > 0
        md = (tmp_path / f"table{table}_quick.md").read_text()
        assert "april reproduce --quick (test)" in md and "## Targets" in md and "QUICK" in md
        meta = json.loads((tmp_path / f"table{table}_quick.json").read_text())["meta"]
        assert set(meta) >= {"command", "date", "machine"}
    latent = [r for r in out[2] if r["input"] == "perceived" and r["m"] == 0][0]
    assert latent["sim_episodes"] > 3  # the latent row learned from simulator episodes of its own
