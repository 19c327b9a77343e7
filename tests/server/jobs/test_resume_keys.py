"""A retry never leaves a finished run with fewer metrics than a clean one (issue 35.3).

The fit phases (fit_gp, fit_perception) report at their own steps (0, the fit's epochs), not at RL
iterations, so the old resume cut — every row past the checkpoint's iteration — dropped the rows of
fits the retry then reused without refitting: a kill -9 before the first checkpoint left a finished
run with no perception curve, one after a checkpoint at an iteration below the fit's epoch count
lost the last epochs and the held-out errors. Real workers, real kill -9, real retries through the
API; the resumed run's (key, step) rows must be exactly a clean run's of the same config and seed.
"""

from __future__ import annotations

import os
import signal
import sqlite3
from collections import Counter
from pathlib import Path
from typing import Any

import pytest

from april.metrics import FIT_KEY_PREFIXES, PERC_LOSS
from tests.support.runs import metric_rows, wait_for, worker_pid
from tests.support.server import TINY, Live

pytestmark = pytest.mark.timeout(720)

# 8 iterations, the first checkpoint at 5, below the auto-encoder's 6 epochs: a cut at 5 reaches
# into the fit's rows (its last epoch and held-out errors are at step 6)
CONFIG: dict[str, Any] = {
    **TINY,
    "seed": 3,
    "input": "perceived",  # an auto-encoder fit (m = n, ω > 0: the policy on s̄, the test on φ_enc)
    # 100 A2C updates an iteration: steps 1 to 5 take seconds, not the tens of milliseconds a tiny
    # iteration takes on a quiet machine, so the kill at the first RL step lands before the checkpoint
    "budget": {
        **TINY["budget"],
        "iterations": 8,
        "checkpoint_every": 5,
        "eval_every": 0,
        "updates_per_iter": 100,
    },
    "perception": {"epochs": 6},
}


def _rl_step(db: Path, run_id: int) -> int:
    """The highest RL iteration a run has stored (0: none yet)."""
    with sqlite3.connect(db) as conn:
        fits = " AND ".join(f"key NOT LIKE '{p}%'" for p in FIT_KEY_PREFIXES)
        row = conn.execute(f"SELECT max(step) FROM metric WHERE run_id = ? AND {fits}", (run_id,)).fetchone()
    return int(row[0] or 0)


def _kill_and_retry(live: Live, db: Path, run_id: int, when: str) -> str:
    """kill -9 the run's worker at ``when`` ('first RL step': step 1 stored, no checkpoint yet;
    'checkpoint': the first policy.pt written), retry it, wait for it to succeed; its run.log."""
    pid = worker_pid(live, run_id)
    ckpt = live.settings.artifacts_dir / str(run_id) / "policy.pt"
    if when == "first RL step":
        wait_for(lambda: _rl_step(db, run_id) >= 1, 240, "the first RL iteration's rows")
    else:
        wait_for(ckpt.exists, 240, "the first checkpoint")
    os.kill(pid, signal.SIGKILL)
    assert (when == "first RL step") != ckpt.exists(), (
        f"killed at {when}, checkpoint present: {ckpt.exists()}"
    )
    assert live.wait_status(run_id, {"failed", "succeeded"}, 60)["status"] == "failed"
    assert live.client.post(f"/api/runs/{run_id}/retry").status_code == 200
    done = live.wait_status(run_id, {"failed", "succeeded", "cancelled"}, 300)
    assert done["status"] == "succeeded", done.get("error")
    return (live.settings.artifacts_dir / str(run_id) / "run.log").read_text()


def test_a_retry_keeps_every_key_and_row_of_a_clean_run(live_jobs: Live) -> None:
    """One run at a time (the dispatcher runs one; a retry queues behind what is queued): a clean
    run, then one killed at its first RL step, then one killed after its first checkpoint."""
    db = live_jobs.settings.db_path
    assert db is not None

    def submit(name: str) -> int:
        return int(live_jobs.client.post("/api/runs", json={**CONFIG, "name": name}).json()["id"])

    clean = submit("clean")
    assert live_jobs.wait_status(clean, {"succeeded", "failed"}, 300)["status"] == "succeeded"
    early = submit("killed at step 1")
    log_early = _kill_and_retry(live_jobs, db, early, "first RL step")
    late = submit("killed after a checkpoint")
    log_late = _kill_and_retry(live_jobs, db, late, "checkpoint")
    assert "resumes after iteration -1" in log_early, log_early[-2000:]
    assert "resumes after iteration 5 " in log_late, log_late[-2000:]
    want = sorted(metric_rows(db, clean))
    assert Counter(k for k, _ in want)[PERC_LOSS] == 6  # the fit's curve is there to lose
    for run_id in (early, late):
        got = sorted(metric_rows(db, run_id))
        missing, extra = Counter(want) - Counter(got), Counter(got) - Counter(want)
        assert not missing and not extra, f"run {run_id}: missing {sorted(missing)}, extra {sorted(extra)}"
