"""The job queue with the local executor, on the real pipeline: end to end, cancel, kill -9, restart.

Each test spawns real worker processes (≈5-10 s of imports each on this machine) running
``april.pipeline.run`` on a tiny budget; the fault tests use a longer one so the run is still
executing when the test acts.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable

import httpx
import pytest

from april.metrics import FINAL_LEN
from server.settings import Settings
from tests.support.runs import long_run, metric_count, pid_alive, wait_for, worker_pid
from tests.support.server import TINY, Live, sse_events

pytestmark = pytest.mark.timeout(300)


def test_tiny_run_end_to_end_through_sse(live_jobs: Live) -> None:
    run = live_jobs.client.post("/api/runs", json={**TINY, "name": "tiny", "group": "e2e"}).json()
    statuses, phases, metric_keys = [], set(), set()
    with httpx.Client(base_url=live_jobs.url, timeout=httpx.Timeout(10, read=180)) as c:
        with c.stream("GET", f"/api/runs/{run['id']}/events") as r:
            for ev in sse_events(r):
                if ev.event == "status":
                    statuses.append(ev.data["status"])
                    if ev.data["status"] in ("succeeded", "failed", "cancelled"):
                        break
                elif ev.event == "progress":
                    phases.add(ev.data["phase"])
                elif ev.event == "metrics":
                    metric_keys.update(p[0] for p in ev.data["points"])
    done = live_jobs.client.get(f"/api/runs/{run['id']}").json()
    assert statuses[-1] == "succeeded", done["error"]
    assert "running" in statuses and {"explore", "evaluate"} <= phases
    assert FINAL_LEN in metric_keys and 1 <= done["final"][FINAL_LEN] <= 50
    series = live_jobs.client.get(f"/api/runs/{run['id']}/metrics", params={"keys": FINAL_LEN}).json()[
        "series"
    ]
    assert series[FINAL_LEN]["values"] == [pytest.approx(done["final"][FINAL_LEN], rel=1e-14)]
    episodes = live_jobs.client.get(f"/api/runs/{run['id']}/episodes", params={"trajectory": True}).json()
    assert len(episodes) == TINY["budget"]["eval_episodes"]
    assert all(len(e["trajectory"]["actions"]) == e["length"] for e in episodes)
    arts = {a["name"] for a in live_jobs.client.get(f"/api/runs/{run['id']}/artifacts").json()}
    assert "policy.pt" in arts
    assert live_jobs.client.get(f"/api/runs/{run['id']}/artifacts/policy.pt").status_code == 200
    rows = live_jobs.client.get("/api/compare", params={"group": "e2e"}).json()["rows"]
    assert len(rows) == 1 and rows[0]["runs"] == [run["id"]] and rows[0]["paper_avg_len"] == 3.10
    assert rows[0]["metrics"][FINAL_LEN]["mean"] == done["final"][FINAL_LEN]


def test_cancel_running_and_queued(live_jobs: Live) -> None:
    a = live_jobs.client.post("/api/runs", json=long_run(100_000)).json()
    b = live_jobs.client.post("/api/runs", json=TINY).json()  # queued behind a (concurrency 1)
    pid = worker_pid(live_jobs, a["id"])
    wait_for(lambda: metric_count(live_jobs.client, a["id"]) > 0, 120, "the first metrics")
    assert live_jobs.client.get(f"/api/runs/{b['id']}").json()["status"] == "queued"
    assert live_jobs.client.post(f"/api/runs/{b['id']}/cancel").json()["status"] == "cancelled"
    t0 = time.monotonic()
    assert live_jobs.client.post(f"/api/runs/{a['id']}/cancel").json()["cancel_requested"] is True
    done = live_jobs.wait_status(a["id"], {"cancelled", "failed", "succeeded"}, 30)
    assert done["status"] == "cancelled" and time.monotonic() - t0 < 6.0
    assert not pid_alive(pid)
    assert live_jobs.client.get(f"/api/runs/{b['id']}").json()["status"] == "cancelled"  # never started
    assert "reports flushed; worker exits" in live_jobs.client.get(f"/api/runs/{a['id']}/log").text


def test_kill9_worker_fails_the_run_and_keeps_its_metrics(live_jobs: Live) -> None:
    a = live_jobs.client.post("/api/runs", json=long_run(100_000)).json()
    pid = worker_pid(live_jobs, a["id"])
    before = wait_for(lambda: metric_count(live_jobs.client, a["id"]), 120, "the first metrics")
    os.kill(pid, signal.SIGKILL)
    done = live_jobs.wait_status(a["id"], {"failed", "cancelled", "succeeded"}, 30)
    assert done["status"] == "failed"
    assert f"worker process {pid} killed by signal 9 (SIGKILL)" in done["error"]
    assert "--- log tail ---" in done["error"] and "starting, attempt 1" in done["error"]
    assert metric_count(live_jobs.client, a["id"]) >= before
    assert live_jobs.client.get("/api/health").status_code == 200
    r = live_jobs.client.post(f"/api/runs/{a['id']}/retry")  # the server keeps serving and queueing
    assert r.status_code == 200 and r.json()["status"] in ("queued", "running")
    live_jobs.client.post(f"/api/runs/{a['id']}/cancel")


def test_graceful_stop_leaves_the_run_interrupted_and_the_next_start_resumes_it(
    make_settings: Callable[..., Settings],
) -> None:
    from tests.support.server import ThreadServer

    with ThreadServer(make_settings()) as lv:
        a = lv.client.post("/api/runs", json=long_run(100_000)).json()
        pid = worker_pid(lv, a["id"])
        wait_for(lambda: metric_count(lv.client, a["id"]) > 0, 120, "the first metrics")
    assert not pid_alive(pid)  # the server stopped its worker on the way down
    with ThreadServer(make_settings(dispatcher=False)) as lv:
        run = lv.client.get(f"/api/runs/{a['id']}").json()
        assert run["status"] == "interrupted" and "server stopped" in run["error"]
    with ThreadServer(make_settings()) as lv:
        run = lv.wait_status(a["id"], {"running"}, 30)
        assert run["attempts"] == 2
        wait_for(
            lambda: "resumes after iteration" in lv.client.get(f"/api/runs/{a['id']}/log").text, 60, "resume"
        )
        lv.client.post(f"/api/runs/{a['id']}/cancel")
        assert lv.wait_status(a["id"], {"cancelled"}, 30)["status"] == "cancelled"
