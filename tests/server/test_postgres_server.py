"""The same server on PostgreSQL (issue 38), end to end over HTTP: a run launched through the API
trains to ``succeeded`` with its metrics and episodes, its event stream resumes after an id, and the
Compare table reads the same as on SQLite for the same runs; a second server on the database is
refused, and a killed server's lock is free at once. A real PostgreSQL server the test session
started (``pg_server`` in ``tests/server/conftest.py``), real ``python -m server`` processes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import httpx

from april.metrics import FINAL_LEN
from benchmarks.process import REPO_ROOT
from server.models import RunStatus
from server.store import crud
from server.store.db import init_db, make_engine, read_session, write_session
from tests.support.server import TINY, ServerProcess, ThreadServer, sse_events, stored_counts


def _copy_for_compare(src_url: str, dst_url: str, run_id: int) -> int:
    """The run as the comparison reads it (config, final metrics, eval episodes) into another database."""
    from april.config import RunConfig

    src, dst = make_engine(src_url), make_engine(dst_url)
    init_db(dst)
    with read_session(src) as s:
        run = crud.get_run(s, run_id=run_id)
        assert run is not None
        eps = crud.list_episodes(s, run_id=run_id, phase="eval", limit=1000)
        rows = [{"phase": e.phase, "index": e.index, "length": e.length, "success": e.success, "data": e.data,
                 "frames_path": None} for e in eps]  # fmt: skip
        cfg, final = RunConfig.model_validate_json(run.config), json.loads(run.final or "{}")
    with write_session(dst) as s:
        copy = int(crud.create_run(s, cfg=cfg).id or 0)
        crud.add_episodes(s, run_id=copy, rows=rows)
        crud.set_status(s, run_id=copy, status=RunStatus.succeeded, final=final)
    src.dispose()
    dst.dispose()
    return copy


def test_a_run_launched_through_the_api_on_postgres_finishes_and_compares_as_on_sqlite(
    make_settings: Any, pg_url: str, tmp_path: Path
) -> None:
    with ThreadServer(make_settings(database_url=pg_url)) as lv:
        assert lv.client.get("/api/health").json()["status"] == "ok"
        r = lv.client.post("/api/runs", json={**TINY, "name": "on postgres", "group": "pg", "seed": 3})
        assert r.status_code == 201, r.text
        run_id = r.json()["id"]
        done = lv.wait_status(run_id, {"succeeded", "failed"}, timeout=300)
        assert done["status"] == "succeeded", done["error"]
        metrics, episodes, artifacts = stored_counts(pg_url, run_id)
        assert metrics > 10 and episodes >= TINY["budget"]["eval_episodes"] and artifacts > 0
        series = lv.client.get(f"/api/runs/{run_id}/metrics").json()["series"]
        assert FINAL_LEN in done["final"] and all(s["steps"] == sorted(s["steps"]) for s in series.values())
        eps = lv.client.get(f"/api/runs/{run_id}/episodes", params={"phase": "eval"}).json()
        assert len(eps) == TINY["budget"]["eval_episodes"]
        one = lv.client.get(f"/api/runs/{run_id}/episodes/{eps[0]['id']}").json()
        assert one["trajectory"] is not None
        assert lv.client.get("/api/runs", params={"param": "seed=3", "config": "false"}).json()["count"] == 1

        # the run's event stream resumed after its third event: the rest of the log, in id order
        with read_session(make_engine(pg_url)) as s:
            stored = crud.events_after(s, after_id=0, run_id=run_id, limit=100_000)
        after = stored[2].id
        got: list[int] = []
        with lv.client.stream("GET", f"/api/runs/{run_id}/events", headers={"Last-Event-ID": str(after)},
                              timeout=30) as resp:  # fmt: skip
            for ev in sse_events(resp):
                if ev.event == "ready":
                    break
                if ev.id is not None:  # (the stream's opening comment-like message has none)
                    got.append(int(ev.id))
        assert got == [e.id for e in stored if e.id > after and e.data is not None]
        points = sum(len(json.loads(e.data)["points"]) for e in stored if e.kind == "metrics" and e.data)
        assert points == metrics  # every stored point is in the log once

        pg_table = lv.client.get("/api/compare", params={"ids": str(run_id)}).json()
        pg_csv = lv.client.get("/api/compare", params={"ids": str(run_id), "format": "csv"}).text

    sqlite_url = f"sqlite:///{tmp_path / 'same.db'}"
    copy = _copy_for_compare(pg_url, sqlite_url, run_id)
    with ThreadServer(make_settings(database_url=sqlite_url, dispatcher=False)) as lv:
        sq_table = lv.client.get("/api/compare", params={"ids": str(copy)}).json()
        sq_csv = lv.client.get("/api/compare", params={"ids": str(copy), "format": "csv"}).text
    assert copy == run_id  # both fresh databases: the same id
    assert pg_table == sq_table and pg_csv == sq_csv
    assert pg_table["rows"][0]["metrics"][FINAL_LEN]["count"] == 1


def test_two_servers_on_one_postgres_database_the_second_is_refused(pg_url: str, tmp_path: Path) -> None:
    first = ServerProcess.in_folder(tmp_path / "a", database_url=pg_url, dispatcher=False)
    first.start()
    try:
        second = subprocess.run([sys.executable, "-m", "server"], cwd=REPO_ROOT, capture_output=True, text=True,
                                env={**ServerProcess.in_folder(tmp_path / "b", database_url=pg_url).env()},
                                timeout=120)  # fmt: skip
        assert second.returncode == 1, second.stderr[-2000:]
        err = second.stderr.strip().splitlines()[-1]
        assert err.startswith("error: database postgresql+psycopg://postgres@127.0.0.1:")
        assert f"already served by pid {first.proc.pid} (APRiL Lab server, port {first.port})" in err  # type: ignore[union-attr]
        assert httpx.get(f"{first.url}/api/health").status_code == 200  # the first is untouched
        first.kill()  # no cleanup runs: the kernel closes its connection, PostgreSQL drops the lock
        again = ServerProcess.in_folder(tmp_path / "c", database_url=pg_url, dispatcher=False)
        again.start(timeout_s=60)  # the lock went with the killed server
        again.stop()
    finally:
        first.stop()
