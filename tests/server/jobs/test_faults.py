"""Faults on the real pipeline (issue 23): a second server on the same file while a run executes,
kill -9 of the server with an immediate restart (its worker still flushing), a worker that fails
before the core starts (a stored config that no longer validates, a corrupted checkpoint). Each
checks rows before = rows after, no duplicate, and what the user sees (state, error, run.log)."""

from __future__ import annotations

import json
import sqlite3
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

from april.metrics import RL_BUFFER_EPISODES
from april.pipeline import CHECKPOINT
from server.settings import Settings
from tests.support.runs import event_points, long_run, metric_rows, pid_alive, wait_for
from tests.support.server import TINY, Live, ServerProcess, ThreadServer, free_port

pytestmark = pytest.mark.timeout(400)

ITERATIONS = 20


def test_second_server_and_kill9_restart_leave_no_duplicate(
    make_settings: Callable[..., Settings], tmp_path: Path
) -> None:
    settings = make_settings()
    db = settings.db_path
    assert db is not None
    server = ServerProcess(settings, tmp_path / "server.log")
    try:
        client = server.start()
        # 100 updates an iteration (~0.8 s on a quiet core, not ~0.07 s): the run must outlast the
        # second server's refusal (~2 s), which a quiet CI machine's 80 light iterations did not.
        paced = long_run(ITERATIONS, name="a")
        a = client.post(
            "/api/runs", json={**paced, "budget": {**paced["budget"], "updates_per_iter": 100}}
        ).json()

        def a_step() -> int:
            s = client.get(f"/api/runs/{a['id']}/metrics", params={"keys": RL_BUFFER_EPISODES}).json()[
                "series"
            ]
            return (s.get(RL_BUFFER_EPISODES) or {"steps": [0]})["steps"][-1]

        wait_for(lambda: a_step() >= 5, 240, "run a to pass a checkpoint")
        pid = int(client.get(f"/api/runs/{a['id']}").json()["worker"])
        # A second server on the same file (the double run): refused, the run untouched.
        second = ServerProcess(make_settings(port=free_port()), tmp_path / "second.log")
        assert second.spawn().wait(timeout=60) == 1
        said = second.log_path.read_text()
        assert "error: database" in said and "already served by pid" in said and "Traceback" not in said, said
        now = client.get(f"/api/runs/{a['id']}").json()
        assert now["status"] == "running" and now["attempts"] == 1 and now["worker"] == str(pid), now
        # kill -9 of the server, restarted at once: its worker may still be flushing. A run queued
        # behind the running one is run after the restart, and the orphaned worker is gone within a
        # second (docs/reliability.md: woken by its spawn pipe, not by polling its parent's pid)
        b = client.post("/api/runs", json={**TINY, "name": "b"}).json()
        client.close()
        killed, killed_at = time.monotonic(), f"{time.time() % 60:.3f} s past the minute"
        server.kill()  # SIGKILL: no shutdown hook runs
        while pid_alive(pid) and time.monotonic() - killed < 10:
            time.sleep(0.01)
        gone_s = time.monotonic() - killed
        run_log = (settings.artifacts_dir / str(a["id"]) / "run.log").read_text()
        gone = "\n".join(line for line in run_log.splitlines() if "is gone" in line or "flushed in" in line)
        assert not pid_alive(pid) and gone_s < 1.0, (
            f"the orphaned worker took {gone_s:.2f} s (killed at {killed_at}):\n{gone}"
        )
        client = server.start()
        first = client.get(f"/api/runs/{a['id']}").json()
        assert first["status"] in ("queued", "running") and first["attempts"] >= 1
        live = Live(str(client.base_url), settings, client)
        done = live.wait_status(a["id"], {"succeeded", "failed"}, 300)
        assert done["status"] == "succeeded", done["error"]
        assert done["attempts"] == 2 and not pid_alive(pid)
        done_b = live.wait_status(b["id"], {"succeeded", "failed"}, 240)
        assert done_b["status"] == "succeeded" and done_b["attempts"] == 1, done_b["error"]
        rows = metric_rows(db, a["id"])
        dup_rows = [kv for kv, n in Counter(rows).items() if n > 1]
        assert not dup_rows, dup_rows[:10]
        steps = sorted(s for k, s in rows if k == RL_BUFFER_EPISODES)
        assert steps == list(range(1, ITERATIONS + 1))  # none lost, none twice
        with httpx.Client(base_url=client.base_url, timeout=httpx.Timeout(10, read=60)) as c:
            points = event_points(c, a["id"])
        dup_points = [kv for kv, n in Counter(points).items() if n > 1]
        assert not dup_points, dup_points[:10]  # no point a client would draw twice
        assert sorted(points) == sorted(rows)  # the event log says what the table holds
        with sqlite3.connect(db) as conn:
            final = json.loads(conn.execute("SELECT final FROM run WHERE id = ?", (a["id"],)).fetchone()[0])
        on_disk = json.loads((settings.run_dir(a["id"]) / "final.json").read_text())
        assert {k: on_disk[k] for k in final if k in on_disk} == {k: final[k] for k in final if k in on_disk}
        log = client.get(f"/api/runs/{a['id']}/log", params={"tail": 2000}).text
        assert "resumes after iteration" in log
        client.close()
    finally:
        server.stop()


def test_a_worker_that_fails_before_the_core_says_why(make_settings: Callable[..., Settings]) -> None:
    with ThreadServer(make_settings()) as lv:
        # A config stored by an older server that no longer validates (Infinity stored as null).
        bad = lv.client.post("/api/runs", json={**TINY, "name": "bad"}).json()
        with sqlite3.connect(lv.settings.db_path) as conn:  # type: ignore[arg-type]
            cfg = json.loads(conn.execute("SELECT config FROM run WHERE id = ?", (bad["id"],)).fetchone()[0])
            cfg["a2c"]["alpha"] = None
            conn.execute("UPDATE run SET config = ? WHERE id = ?", (json.dumps(cfg), bad["id"]))
        done = lv.wait_status(bad["id"], {"failed", "succeeded"}, 120)
        assert done["status"] == "failed"
        assert "could not start" in done["error"] and "a2c.alpha" in done["error"], done["error"]
        log = lv.client.get(f"/api/runs/{bad['id']}/log").text
        assert "a2c.alpha" in log and "could not start" in log, log  # not an empty run.log
        # A corrupted checkpoint met by a retry.
        run = lv.client.post("/api/runs", json={**TINY, "name": "corrupt"}).json()
        done = lv.wait_status(run["id"], {"failed", "succeeded"}, 180)
        assert done["status"] == "succeeded", done["error"]
        rows_before = metric_rows(lv.settings.db_path, run["id"])  # type: ignore[arg-type]
        ckpt = lv.settings.run_dir(run["id"]) / CHECKPOINT
        ckpt.write_bytes(b"\x00not a checkpoint" * 10)
        with sqlite3.connect(lv.settings.db_path) as conn:  # type: ignore[arg-type]
            conn.execute("UPDATE run SET status = 'failed' WHERE id = ?", (run["id"],))
        assert lv.client.post(f"/api/runs/{run['id']}/retry").status_code == 200
        done = lv.wait_status(run["id"], {"failed", "succeeded"}, 120)
        assert done["status"] == "failed" and done["attempts"] == 2
        assert "could not start" in done["error"] and "--- log tail ---" in done["error"], done["error"]
        assert metric_rows(lv.settings.db_path, run["id"]) == rows_before  # type: ignore[arg-type]
        time.sleep(0.2)
        assert lv.client.get("/api/health").status_code == 200
