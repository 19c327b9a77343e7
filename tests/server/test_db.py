"""The SQLite layer: WAL and busy_timeout on every connection, IMMEDIATE writes, schema migrations."""

from __future__ import annotations

import json
import sqlite3
import threading
import time
from pathlib import Path

import pytest
from sqlalchemy import inspect, text

from server.store.db import SCHEMA_VERSION, init_db, make_engine, read_session, schema_version, write_session

# The v1 schema as the first server wrote it (no schema_version table, no run.heartbeat_at,
# no episode.frames_path): a newer server must open it without losing a row.
V1_DDL = """
CREATE TABLE run (id INTEGER PRIMARY KEY, name VARCHAR NOT NULL, "group" VARCHAR NOT NULL, env VARCHAR NOT NULL,
  input VARCHAR NOT NULL, n INTEGER, m INTEGER, omega FLOAT, seed INTEGER NOT NULL, config TEXT NOT NULL,
  status VARCHAR NOT NULL, created_at DATETIME NOT NULL, started_at DATETIME, finished_at DATETIME, error TEXT,
  phase VARCHAR NOT NULL, progress FLOAT NOT NULL, message VARCHAR NOT NULL, executor VARCHAR NOT NULL,
  worker VARCHAR NOT NULL, attempts INTEGER NOT NULL, cancel_requested BOOLEAN NOT NULL, final TEXT);
CREATE TABLE metric (id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL REFERENCES run(id), key VARCHAR NOT NULL,
  step INTEGER NOT NULL, value FLOAT NOT NULL, wall_time FLOAT NOT NULL);
CREATE TABLE episode (id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL REFERENCES run(id), phase VARCHAR NOT NULL,
  "index" INTEGER NOT NULL, length INTEGER NOT NULL, success BOOLEAN NOT NULL, data TEXT NOT NULL,
  created_at DATETIME NOT NULL);
INSERT INTO run VALUES (1, 'old', '', 'reach', 'gt', NULL, NULL, NULL, 0, '{}', 'succeeded',
  '2026-01-01 00:00:00.000000', NULL, NULL, NULL, '', 1.0, '', 'local', '', 1, 0, '{"final/avg_len": 4.0}');
INSERT INTO metric VALUES (1, 1, 'eval/avg_len', 3, 4.0, 0.0);
INSERT INTO episode VALUES (1, 1, 'eval', 0, 4, 1, '{}', '2026-01-01 00:00:00.000000');
"""


def test_connections_use_wal_and_busy_timeout(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    init_db(engine)
    with engine.connect() as conn:
        assert conn.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
        assert conn.exec_driver_sql("PRAGMA busy_timeout").scalar() == 30_000
        assert conn.exec_driver_sql("PRAGMA foreign_keys").scalar() == 1


def test_write_sessions_begin_immediate_so_a_second_writer_waits(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    init_db(engine)
    order: list[str] = []
    entered = threading.Event()

    def first() -> None:
        with write_session(engine) as s:
            entered.set()
            s.connection().exec_driver_sql("INSERT INTO event (kind, data, created_at) VALUES ('a', '{}', 0)")
            time.sleep(0.5)
            order.append("first-commit")

    t = threading.Thread(target=first)
    t.start()
    entered.wait(5)
    started = time.monotonic()
    with write_session(engine) as s:  # must block on the write lock, not fail with "locked"
        order.append("second-begin")
        s.connection().exec_driver_sql("INSERT INTO event (kind, data, created_at) VALUES ('b', '{}', 0)")
    t.join()
    assert order == ["first-commit", "second-begin"]
    assert time.monotonic() - started > 0.3
    # A raw sqlite3 connection sees the write lock taken at BEGIN (IMMEDIATE), before any statement.
    with write_session(engine):
        other = sqlite3.connect(tmp_path / "x.db", timeout=0)
        with pytest.raises(sqlite3.OperationalError, match="locked"):
            other.execute("BEGIN IMMEDIATE")
        other.close()
    with read_session(engine) as s:
        assert s.connection().exec_driver_sql("SELECT count(*) FROM event").scalar() == 2


def test_older_database_is_migrated_without_losing_rows(tmp_path: Path) -> None:
    path = tmp_path / "old.db"
    with sqlite3.connect(path) as conn:
        conn.executescript(V1_DDL)
    engine = make_engine(f"sqlite:///{path}")
    assert schema_version(engine) is None
    assert init_db(engine) == 1
    assert schema_version(engine) == SCHEMA_VERSION
    with engine.connect() as conn:
        run = conn.execute(text("SELECT name, status, final, heartbeat_at FROM run WHERE id = 1")).one()
        assert tuple(run) == ("old", "succeeded", '{"final/avg_len": 4.0}', None)
        assert conn.execute(text("SELECT id, value FROM metric")).one() == (1, 4.0)
        assert "ix_metric_cover" in {i["name"] for i in inspect(conn).get_indexes("metric")}
    with write_session(engine) as s:  # v3: a NaN the core reported is stored as NULL
        s.connection().exec_driver_sql(
            "INSERT INTO metric (run_id, key, step, value, wall_time) VALUES (1, 'x', 0, NULL, 0)"
        )
    with engine.connect() as conn:
        assert conn.execute(text("SELECT frames_path FROM episode")).one() == (None,)
        assert conn.execute(text("SELECT count(*) FROM artifact")).scalar() == 0  # new tables made
    assert init_db(engine) == SCHEMA_VERSION  # idempotent


def test_newer_database_is_refused(tmp_path: Path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'x.db'}")
    init_db(engine)
    with write_session(engine) as s:
        s.connection().exec_driver_sql(f"UPDATE schema_version SET version = {SCHEMA_VERSION + 1}")
    with pytest.raises(RuntimeError, match="newer than this server"):
        init_db(engine)


def test_a_runs_stored_progress_never_goes_down(tmp_path: Path) -> None:
    """A resumed attempt reports from 0 again: the run (and its events) keep the furthest point."""
    from april.config import RunConfig
    from server.store import crud

    engine = make_engine(f"sqlite:///{tmp_path / 'p.db'}")
    init_db(engine)
    with write_session(engine) as s:
        run_id = int(crud.create_run(s, cfg=RunConfig()).id or 0)
    seen = []
    for phase, f in (("explore", 0.2), ("update", 0.6), ("explore", 0.05), ("update", 0.7)):
        with write_session(engine) as s:
            crud.update_progress(s, run_id=run_id, phase=phase, fraction=f, message="")
        with read_session(engine) as s:
            seen.append(crud.get_run(s, run_id=run_id).progress)
    assert seen == [0.2, 0.6, 0.6, 0.7]
    with read_session(engine) as s:
        events = [
            e for e in crud.events_after(s, after_id=0, run_id=run_id, limit=100) if e.kind == "progress"
        ]
    assert [json.loads(e.data)["fraction"] for e in events] == [0.2, 0.6, 0.6, 0.7]
    engine.dispose()
