"""One owner per database and per run, ids never reused, and a resume that leaves the event log
agreeing with the metric rows: on real SQLite files, real processes holding real locks."""

from __future__ import annotations

import json
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from sqlalchemy.schema import CreateIndex, CreateTable
from sqlmodel import SQLModel

from server.lock import LockHeld, acquire_run_lock, acquire_server_lock, is_locked, run_lock_path
from server.main import create_app
from server.models import Run, RunStatus
from server.reproduce_store import ReproduceStore
from server.settings import REPO_ROOT, Settings
from server.store import crud
from server.store.db import SCHEMA_VERSION, init_db, make_engine, read_session, write_session
from tests.support.server import Live, ThreadServer, sse_events


def test_a_second_app_on_the_same_database_is_refused(make_settings: Callable[..., Settings]) -> None:
    settings = make_settings(dispatcher=False)
    with ThreadServer(settings) as lv:
        with pytest.raises(LockHeld, match="is already served by pid .* one server per database file"):
            create_app(make_settings(dispatcher=False))
        assert lv.client.get("/api/health").status_code == 200
    app = create_app(make_settings(dispatcher=False))  # the lock went with the first server
    app.state.db_lock.release()


def test_the_server_lock_dies_with_its_process(tmp_path: Path) -> None:
    db = tmp_path / "x.db"
    code = f"from server.lock import acquire_server_lock as a; l = a({str(db)!r}, 'holder'); print('held', flush=True); input()"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        with pytest.raises(LockHeld, match=f"pid {proc.pid} \\(holder\\)"):
            acquire_server_lock(db, "second")
        proc.send_signal(signal.SIGKILL)  # no cleanup runs: the kernel drops the lock
        proc.wait(timeout=10)
        acquire_server_lock(db, "second").release()
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize("second_name", ["symlink", "hard link", "symlinked folder"])
def test_a_second_server_through_another_name_of_the_file_is_refused(
    tmp_path: Path, second_name: str
) -> None:
    """The lock belongs to the database file, not to a name: a symlink to the file, a hard link to it
    (another directory: no shared label file) and a symlinked folder all reach the one owner, and a
    real `python -m server` started through that name exits with one `error:` line naming its pid."""
    (tmp_path / "a").mkdir()
    db = tmp_path / "a" / "probe.db"
    sqlite3.connect(db).close()  # a database file already there (a hard link needs one)
    code = f"from server.lock import acquire_server_lock as a; l = a({str(db)!r}, 'holder'); print('held', flush=True); input()"
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "held"
        (tmp_path / "b").mkdir()
        if second_name == "symlink":
            other = tmp_path / "b" / "probe_link.db"
            other.symlink_to(db)
        elif second_name == "hard link":
            other = tmp_path / "b" / "probe_hard.db"
            other.hardlink_to(db)
        else:
            (tmp_path / "c").symlink_to(tmp_path / "a", target_is_directory=True)
            other = tmp_path / "c" / "probe.db"
        refused = f"is already served by pid {proc.pid}\\b.* one server per database file"
        with pytest.raises(LockHeld, match=refused):
            acquire_server_lock(other, "second")
        env = {"APRIL_DATABASE_URL": f"sqlite:///{other}", "APRIL_VIEWER": "false", "APRIL_PORT": "0",
               "PATH": "/usr/bin", "APRIL_ARTIFACTS_DIR": str(tmp_path / "art")}  # fmt: skip
        out = subprocess.run([sys.executable, "-m", "server"], cwd=REPO_ROOT, env=env, capture_output=True,
                             text=True, timeout=60)  # fmt: skip
        lines = [line for line in out.stderr.splitlines() if line.strip()]
        assert out.returncode == 1 and len(lines) == 1, out.stderr
        assert lines[0].startswith("error: database ") and f"served by pid {proc.pid}" in lines[0], out.stderr
        assert not (tmp_path / "art").exists()  # refused before it made anything
    finally:
        proc.kill()
        proc.wait(timeout=10)
    acquire_server_lock(other, "second").release()  # the owner gone: the file is free by any name


def _v3_database(path: Path) -> None:
    """A v3 file as the previous server made it: the same tables without AUTOINCREMENT."""
    engine = make_engine(f"sqlite:///{path}")
    with engine.begin() as conn:
        for table in SQLModel.metadata.sorted_tables:
            ddl = str(CreateTable(table).compile(dialect=engine.dialect)).replace(" AUTOINCREMENT", "")
            conn.exec_driver_sql(ddl)
            for index in table.indexes:
                conn.exec_driver_sql(str(CreateIndex(index).compile(dialect=engine.dialect)))
        conn.exec_driver_sql("INSERT INTO schema_version (id, version) VALUES (1, 3)")
    engine.dispose()
    with sqlite3.connect(path) as db:
        assert (
            "AUTOINCREMENT" not in db.execute("SELECT sql FROM sqlite_master WHERE name='run'").fetchone()[0]
        )


def test_ids_are_never_reused_and_the_v4_migration_keeps_every_row(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    _v3_database(path)
    engine = make_engine(f"sqlite:///{path}")
    with write_session(engine) as s:  # three runs; the newest is deleted (its id survives in an event)
        runs = [crud.create_run(s, cfg=crud.RunConfig(name=f"r{i}")) for i in range(3)]
        crud.add_metrics(s, run_id=runs[0].id, points=[("k", 1, 1.0, 0.0), ("k", 2, 2.0, 0.0)])
    with write_session(engine) as s:
        crud.delete_run(s, run=s.get(Run, runs[2].id))
    with read_session(engine) as s:
        events_before = (
            s.connection().exec_driver_sql("SELECT id, kind, data FROM event ORDER BY id").fetchall()
        )
    assert init_db(engine) == 3
    with sqlite3.connect(path) as db:
        for name in ("run", "event", "episode"):
            sql = db.execute(
                "SELECT sql FROM sqlite_master WHERE type='table' AND name=?", (name,)
            ).fetchone()[0]
            assert "AUTOINCREMENT" in sql, sql
        assert db.execute("SELECT count(*) FROM metric WHERE run_id = ?", (runs[0].id,)).fetchone() == (2,)
        assert db.execute("SELECT id, name FROM run ORDER BY id").fetchall() == [(1, "r0"), (2, "r1")]
        assert db.execute("SELECT id, kind, data FROM event ORDER BY id").fetchall() == events_before
        assert db.execute("PRAGMA foreign_key_check").fetchall() == []
        indexes = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='index'")}
        assert {"ix_run_status", "ix_run_group", "ix_event_run_id", "ix_episode_run_phase_index"} <= indexes
    with write_session(engine) as s:
        new = crud.create_run(s, cfg=crud.RunConfig(name="after"))
    assert new.id == 4  # not 3: run 3 was handed out (and deleted) before the migration
    with read_session(engine) as s:
        assert crud.last_event_id(s) > events_before[-1][0]
    assert init_db(engine) == SCHEMA_VERSION  # idempotent
    engine.dispose()


def test_a_deleted_run_never_gives_its_ids_to_the_next(live: Live) -> None:
    """The issue's case: create A, cancel, delete, create B; B must not get A's id, and an SSE
    client connected throughout must see every event with ids only rising."""
    seen: list[tuple[int, str, dict]] = []
    with httpx.Client(base_url=live.url, timeout=httpx.Timeout(10, read=30)) as c:
        with c.stream("GET", "/api/events") as r:
            events = sse_events(r)
            assert next(events).event == "ready"
            a = live.client.post("/api/runs", json={"name": "A"}).json()
            live.client.post(f"/api/runs/{a['id']}/cancel")
            b: dict = {"id": None}
            for ev in events:  # a missed event would leave this loop waiting until the read timeout
                seen.append((int(ev.id or 0), ev.event, ev.data))
                if ev.event == "status" and ev.data.get("status") == "cancelled":  # A's, seen: now delete
                    assert live.client.delete(f"/api/runs/{a['id']}").status_code == 204
                    b = live.client.post("/api/runs", json={"name": "B"}).json()
                if ev.event == "status" and ev.data["run_id"] == b["id"]:
                    break
    assert b["id"] > a["id"]
    ids = [i for i, _, _ in seen]
    assert ids == sorted(set(ids)), ids  # strictly rising: none reused
    assert [(k, d.get("status")) for _, k, d in seen] == [
        ("status", "queued"),
        ("status", "cancelled"),
        ("deleted", None),
        ("status", "queued"),
    ]


def test_a_resume_cuts_the_event_log_like_the_metric_rows(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    init_db(engine)
    with write_session(engine) as s:
        run = crud.create_run(s, cfg=crud.RunConfig(name="r"))
    for lo in range(0, 10, 3):  # batches straddling the checkpoint at step 4
        with write_session(engine) as s:
            crud.add_metrics(
                s, run_id=run.id, points=[(k, i, float(i), 0.0) for i in range(lo, lo + 3) for k in "ab"]
            )
            crud.add_event(s, run_id=run.id, kind="episode", data={"run_id": run.id, "count": 1})
    with write_session(engine) as s:
        assert crud.forget_after(s, run_id=run.id, after=4) == 2 * 7  # steps 5..11 of a and b
    with read_session(engine) as s:
        conn = s.connection()
        rows = sorted(conn.exec_driver_sql("SELECT key, step FROM metric").fetchall())
        events = [
            (e.kind, e.data) for e in crud.events_after(s, after_id=0, run_id=run.id) if e.data is not None
        ]
        # stored once: the metrics events hold no copy of a point, the stream reads them from the rows
        copies = conn.exec_driver_sql("SELECT count(*) FROM event WHERE data LIKE '%points%'").scalar()
    assert copies == 0
    points = [(p[0], p[1]) for kind, data in events if kind == "metrics" for p in json.loads(data)["points"]]
    assert rows == sorted(points) == [(k, i) for k in "ab" for i in range(5)]
    assert not [k for k, _ in events if k == "episode"]
    assert json.loads(events[-1][1]) == {"run_id": run.id, "status": "running", "resumed_after_step": 4}
    engine.dispose()


def test_orphans_are_requeued_only_once_their_worker_is_gone(make_settings: Callable[..., Settings]) -> None:
    """A run left ``running`` whose worker still holds its lock (here a process holding it, as a
    worker of a killed server does while it flushes) stays running; once that process dies (kill -9)
    the server re-queues it and runs it again."""
    settings = make_settings(dispatcher=False)
    engine = make_engine(settings.database_url)
    init_db(engine)
    with write_session(engine) as s:
        run = crud.create_run(s, cfg=crud.RunConfig(name="orphan"))
        crud.claim_next_run(s, executor="local")
    engine.dispose()
    run_dir = settings.run_dir(run.id)
    code = (f"from server.lock import acquire_run_lock as a; l = a({str(run_dir)!r}, 'old worker'); "
            "print('held', flush=True); input()")  # fmt: skip
    holder = subprocess.Popen([sys.executable, "-c", code], cwd=REPO_ROOT, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "held"
        assert is_locked(run_lock_path(run_dir))
        with pytest.raises(LockHeld, match="old worker"):
            acquire_run_lock(run_dir, "second worker", wait_s=0.3)
        with ThreadServer(make_settings(concurrency=1)) as lv:
            time.sleep(1.5)  # several dispatcher ticks
            now = lv.client.get(f"/api/runs/{run.id}").json()
            assert now["status"] == "running" and now["attempts"] == 1, now  # not re-queued: alive
            holder.send_signal(signal.SIGKILL)
            holder.wait(timeout=10)
            deadline = time.monotonic() + 30
            while lv.client.get(f"/api/runs/{run.id}").json()["attempts"] < 2:
                assert time.monotonic() < deadline, "the orphan was never re-queued"
                time.sleep(0.1)
            lv.client.post(f"/api/runs/{run.id}/cancel")
            done = lv.wait_status(run.id, {"cancelled", "failed", "succeeded"}, 60)
            assert done["status"] == "cancelled", done
    finally:
        if holder.poll() is None:
            holder.kill()


def test_a_resumed_attempt_replaces_a_redone_point_instead_of_adding_one(tmp_path: Path) -> None:
    """The evaluate phase runs again after a checkpoint at the last iteration: its points at that
    step replace the first attempt's, in the table and in the event log (final.json then agrees)."""
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    init_db(engine)
    with write_session(engine) as s:
        run = crud.create_run(s, cfg=crud.RunConfig(name="r"))
        crud.add_metrics(s, run_id=run.id, points=[("loop", 24, 1.0, 0.0), ("final/avg_len", 24, 2.33, 0.0)])
    with write_session(engine) as s:
        crud.add_metrics(s, run_id=run.id, points=[("final/avg_len", 24, 1.33, 1.0), ("x", 25, 5.0, 1.0)],
                         replace_upto=24)  # fmt: skip
    with read_session(engine) as s:
        conn = s.connection()
        rows = sorted(conn.exec_driver_sql("SELECT key, step, value FROM metric").fetchall())
        events = [
            json.loads(e.data) for e in crud.events_after(s, after_id=0) if e.kind == "metrics" and e.data
        ]
    assert rows == [("final/avg_len", 24, 1.33), ("loop", 24, 1.0), ("x", 25, 5.0)]
    points = sorted((p[0], p[1], p[2]) for e in events for p in e["points"])
    assert points == rows
    engine.dispose()


_HOLD_ROW = """
import sys
from pathlib import Path
from april.reproduce import ROWS, row_config
from server.reproduce_store import ReproduceStore
row = next(r for r in ROWS if r.table == 2 and r.input == "gt")
store = ReproduceStore(Path(sys.argv[1]), Path(sys.argv[2]))
rec = store.start(row, row_config(row, 0, quick=True), quick=True)
rec.sink.metric("rl/loss", 2.5, 1)
rec.sink.flush()
print(rec.run_id, flush=True)
input()
"""


def _hold_row(db: Path, arts: Path) -> tuple[subprocess.Popen[str], int]:
    """A real process that starts one reproduce row, reports a metric and waits (as a seed does)."""
    proc = subprocess.Popen([sys.executable, "-c", _HOLD_ROW, str(db), str(arts)], cwd=REPO_ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)  # fmt: skip
    assert proc.stdout is not None
    line = proc.stdout.readline().strip()
    assert line.isdigit(), f"the row process did not start: {line!r}"
    return proc, int(line)


def test_rows_of_a_killed_reproduce_are_failed_with_the_reason_and_keep_their_metrics(
    make_settings: Callable[..., Settings],
) -> None:
    """kill -9 of an `april reproduce` leaves its rows `running`; the next `april reproduce` on the
    file (and a server, at its start and while it runs) marks them failed saying why, keeping their
    metrics, while a row whose process is alive stays running."""
    settings = make_settings(dispatcher=False)
    db, arts = Path(settings.database_url.removeprefix("sqlite:///")), settings.artifacts_dir
    killed, killed_id = _hold_row(db, arts)
    alive, alive_id = _hold_row(db, arts)
    try:
        killed.send_signal(signal.SIGKILL)
        killed.wait(timeout=10)
        with ReproduceStore(db, arts) as store:  # the next reproduce looks first
            with read_session(store.engine) as s:
                gone, live = crud.get_run(s, run_id=killed_id), crud.get_run(s, run_id=alive_id)
                assert gone is not None and live is not None
                assert gone.status == RunStatus.failed and gone.error == crud.GONE_EXTERNAL
                assert live.status == RunStatus.running
            series, _ = crud.read_metrics(store.engine, run_id=killed_id)
            assert series["rl/loss"]["values"] == [2.5]
        with ThreadServer(make_settings(concurrency=1)) as lv:  # a server sweeps while it runs
            time.sleep(1.0)
            assert lv.client.get(f"/api/runs/{alive_id}").json()["status"] == "running"
            alive.send_signal(signal.SIGKILL)
            alive.wait(timeout=10)
            lv.app.state.dispatcher.fail_gone_reproduce_rows()  # what its next sweep does
            now = lv.client.get(f"/api/runs/{alive_id}").json()
            assert now["status"] == "failed" and "april reproduce process" in now["error"], now
            assert now["attempts"] == 1  # never re-queued
    finally:
        for proc in (killed, alive):
            if proc.poll() is None:
                proc.kill()
