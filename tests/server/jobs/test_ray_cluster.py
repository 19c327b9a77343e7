"""Workers on a Ray cluster that report over HTTP only, with no access to the dashboard's disk.

The test starts its own cluster (``ray start --head --num-cpus=2``, loopback) in another working
directory, with an environment whose database and artifacts paths do not exist, so a worker that
touched either would fail; its jobs carry only the dashboard's URL and a run token. A tiny run
succeeds with the counts its worker sent; a run interrupted by a dashboard stop resumes, after the
restart, on a fresh worker from the checkpoint it downloads, with no point lost or duplicated.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from server.settings import Settings
from server.store import crud
from server.store.db import make_engine, read_session
from tests.support.runs import event_points, long_run, metric_count, wait_for
from tests.support.server import TINY, ThreadServer, free_port, stored_counts

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.timeout(400)
RAY = Path(os.environ.get("VIRTUAL_ENV", Path(__file__).resolve().parents[3] / ".venv")) / "bin" / "ray"


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, Path]]:
    """A 2-CPU Ray head on loopback whose workers see no dashboard database or artifacts folder."""
    if not RAY.exists():
        pytest.skip("ray CLI not installed (the `ray` extra)")
    home = tmp_path_factory.mktemp("worker-home")
    port = free_port()
    env = {**os.environ, "APRIL_DATABASE_URL": "sqlite:////nonexistent/no-such.db",
           "APRIL_ARTIFACTS_DIR": "/nonexistent/artifacts", "APRIL_WORKER_DIR": str(home / "scratch"),
           "RAY_USAGE_STATS_ENABLED": "0"}  # fmt: skip
    start = subprocess.run([str(RAY), "start", "--head", "--num-cpus=2", f"--port={port}", "--node-ip-address=127.0.0.1",
                            "--include-dashboard=false", "--object-store-memory=100000000"],
                           cwd=home, env=env, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert start.returncode == 0, start.stdout + start.stderr
    try:
        yield f"127.0.0.1:{port}", home
    finally:
        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([str(RAY), "stop", "--force"], capture_output=True, timeout=60)


def counts(settings: Settings, run_id: int) -> tuple[int, int, int]:
    return stored_counts(settings.database_url, run_id)


def test_ray_workers_report_over_http_and_resume_elsewhere(
    cluster: tuple[str, Path], make_settings: Callable[..., Settings]
) -> None:
    address, home = cluster
    settings = make_settings(executor="ray", ray_address=address, token="cluster-token-0123456789")
    server = ThreadServer(settings)
    live = server.__enter__()
    try:
        # 1. a tiny run: succeeded, and the dashboard holds exactly what its worker sent
        tiny = live.client.post("/api/runs", json={**TINY, "name": "on-cluster"}).json()
        done = live.wait_status(tiny["id"], {"succeeded", "failed"}, 240)
        assert done["status"] == "succeeded", done["error"]
        assert done["worker"].startswith("ray:")
        log = live.client.get(f"/api/runs/{tiny['id']}/log", params={"tail": 2000}).text
        assert "reports to http://127.0.0.1" in log
        sent = re.search(r"reported (\d+) metric points, (\d+) episodes, (\d+) artifacts", log)
        assert sent, log[-2000:]
        assert counts(settings, tiny["id"]) == tuple(int(x) for x in sent.groups())
        assert int(sent.group(2)) == TINY["budget"]["eval_episodes"]
        names = {a["name"] for a in live.client.get(f"/api/runs/{tiny['id']}/artifacts").json()}
        assert {"policy.pt", "final.json"} <= names
        assert live.client.get(f"/api/runs/{tiny['id']}/artifacts/policy.pt").content[:2] == b"PK"
        assert not list((home / "scratch").glob(f"run-{tiny['id']}-*"))  # scratch cleaned up

        # 2. a longer run, interrupted by a dashboard stop once a checkpoint was uploaded
        long = live.client.post("/api/runs", json=long_run(14)).json()
        ckpt = settings.run_dir(long["id"]) / "policy.pt"
        wait_for(
            lambda: ckpt.exists() and metric_count(live.client, long["id"]) > 0, 240, "an uploaded checkpoint"
        )
    finally:
        server.__exit__()
    stopped = live.client  # closed; read the database directly
    del stopped
    engine = make_engine(settings.database_url)
    with read_session(engine) as s:
        run = crud.get_run(s, run_id=long["id"])
        assert run is not None and run.status == "interrupted", (
            run.status if run else None,
            run.error if run else "",
        )
    engine.dispose()
    time.sleep(3)  # the dashboard stays away a few seconds
    with ThreadServer(settings) as live:
        done = live.wait_status(long["id"], {"succeeded", "failed"}, 300)
        assert done["status"] == "succeeded" and done["attempts"] == 2, done["error"]
        log = live.client.get(f"/api/runs/{long['id']}/log", params={"tail": 5000}).text
        assert "attempt 1" in log and "attempt 2" in log  # attempt 1's log was downloaded and continued
        assert re.search(r"fetched \d+ files of the run folder .*policy\.pt", log), log[-3000:]
        assert re.search(r"resumes after iteration [1-9]", log), log[-3000:]
        series = live.client.get(f"/api/runs/{long['id']}/metrics").json()["series"]
        rows = [(k, s) for k, v in series.items() for s in v["steps"]]
        assert not [kv for kv, n in Counter(rows).items() if n > 1]  # nothing twice
        assert series["rl/buffer_episodes"]["steps"] == list(range(1, 15))  # nothing lost
        assert sorted(event_points(live.client, long["id"])) == sorted(rows)
        assert (
            len(live.client.get(f"/api/runs/{long['id']}/episodes").json()) == TINY["budget"]["eval_episodes"]
        )
    shutil.rmtree(home / "scratch", ignore_errors=True)
