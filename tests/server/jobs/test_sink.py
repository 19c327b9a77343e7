"""The worker's DBSink on a real SQLite file: concurrent writers lose nothing, a failed write is kept."""

from __future__ import annotations

import json
import multiprocessing as mp
from pathlib import Path

import pytest
from sqlalchemy.exc import OperationalError

from april.config import RunConfig
from server.jobs.sink import DBSink
from server.store import crud
from server.store.db import init_db, make_engine, read_session, write_session


def _write(url: str, run_id: int, points: int, out: mp.Queue) -> None:
    sink = DBSink(make_engine(url), run_id, Path("/nonexistent"), max_batch=500)
    for i in range(points):
        sink.metric("k", float(i), i)
    sink.close()
    out.put((run_id, sink.points_written, sink.locked_errors))


def _runs(url: str, count: int) -> list[int]:
    engine = make_engine(url)
    init_db(engine)
    with write_session(engine) as s:
        return [int(crud.create_run(s, cfg=RunConfig()).id or 0) for _ in range(count)]


def _count(url: str, run_id: int) -> int:
    with read_session(make_engine(url)) as s:
        return int(
            s.connection().exec_driver_sql(f"SELECT count(*) FROM metric WHERE run_id={run_id}").scalar()
        )


def test_two_writer_processes_lose_nothing_and_never_see_locked(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'x.db'}"
    ids = _runs(url, 2)
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    procs = [ctx.Process(target=_write, args=(url, r, 20_000, out)) for r in ids]
    for p in procs:
        p.start()
    reports = sorted(out.get(timeout=120) for _ in procs)
    for p in procs:
        p.join(timeout=30)
    assert reports == [(ids[0], 20_000, 0), (ids[1], 20_000, 0)]
    assert [_count(url, r) for r in ids] == [20_000, 20_000]
    series, _ = crud.read_metrics(make_engine(url), run_id=ids[1])
    assert series["k"]["steps"] == list(range(20_000))


def test_a_failed_write_keeps_the_batch_for_the_next_flush(tmp_path: Path) -> None:
    url = f"sqlite:///{tmp_path / 'x.db'}"
    (run_id,) = _runs(url, 1)
    engine = make_engine(url)
    sink = DBSink(engine, run_id, tmp_path, background=False)
    for i in range(10):
        sink.metric("k", float(i), i)
    sink.progress("imagine", 0.3, "iteration 1/2")
    write = sink._write_retrying

    def write_while_the_core_reports(*batch: object) -> None:
        sink.progress("imagine", 0.4, "iteration 2/2")  # the core goes on during the write
        write(*batch)

    sink._write_retrying = write_while_the_core_reports  # type: ignore[method-assign]
    with write_session(engine) as s:  # a real failure: the table is gone for a moment
        s.connection().exec_driver_sql("ALTER TABLE metric RENAME TO metric_away")
    with pytest.raises(OperationalError, match="no such table"):
        sink.flush()
    sink._write_retrying = write  # type: ignore[method-assign]
    with write_session(engine) as s:
        s.connection().exec_driver_sql("ALTER TABLE metric_away RENAME TO metric")
    sink.metric("k", 10.0, 10)
    sink.artifact("missing.pt", tmp_path / "missing.pt")  # logged and skipped, never fatal
    sink.close()
    assert _count(url, run_id) == 11 and sink.points_written == 11
    with read_session(engine) as s:
        assert crud.list_artifacts(s, run_id=run_id) == []
        rows = s.connection().exec_driver_sql(
            f"SELECT data FROM event WHERE run_id={run_id} AND kind='progress' ORDER BY id"
        )
        # one update of the phase, the newer one: not the kept one and the new one side by side
        assert [json.loads(r[0])["fraction"] for r in rows] == [0.4]


def test_every_phase_is_written_even_between_two_flushes(tmp_path: Path) -> None:
    """Progress is coalesced within a phase, never across phases: a phase that starts and ends
    between two flushes (a tiny run's explore) still reaches the event stream, with its last update."""
    url = f"sqlite:///{tmp_path / 'x.db'}"
    (run_id,) = _runs(url, 1)
    engine = make_engine(url)
    sink = DBSink(engine, run_id, tmp_path, background=False)
    for f in (0.0, 0.05, 0.1):
        sink.progress("explore", f, f"step {f}")
    sink.progress("fit_gp", 0.1, "GP")
    sink.progress("explore", 0.12, "again")  # a phase may come back (resume, fine-tune rounds)
    sink.flush()
    sink.progress("imagine", 0.3, "iteration 1/2")
    sink.close()
    with read_session(engine) as s:
        rows = s.connection().exec_driver_sql(
            f"SELECT data FROM event WHERE run_id={run_id} AND kind='progress' ORDER BY id"
        )
        got = [json.loads(r[0]) for r in rows]
        run = crud.get_run(s, run_id=run_id)
    assert [(e["phase"], e["fraction"]) for e in got] == [
        ("explore", 0.1),
        ("fit_gp", 0.1),
        ("explore", 0.12),
        ("imagine", 0.3),
    ]
    assert run is not None and (run.phase, run.progress) == ("imagine", 0.3)
