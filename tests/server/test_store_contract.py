"""The store's contract on both backends (issue 38): every test here runs once on a SQLite file and
once on a fresh database of a real PostgreSQL server this test session started
(``tests/server/conftest.py``: ``db_url``). No mock of either: the same queries of
:mod:`server.store` against the two real databases, and the answers must agree."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
from sqlalchemy import delete, update

from april.config import RunConfig
from april.metrics import FINAL_LEN, FINAL_SUCCESS
from server.compare import compare, to_csv
from server.compare_cache import CompareCache
from server.lock import LockHeld
from server.main import create_app
from server.models import Episode, MetricPoint, Run, RunStatus
from server.store import Batch, SQLStore, crud
from server.store.db import init_db, make_engine, read_session, write_session
from server.store.owner import acquire_owner_lock
from server.store.run_store import EpisodeIn, ProgressIn


@pytest.fixture
def engine(db_url: str) -> Any:
    engine = make_engine(db_url)
    assert init_db(engine) == 0
    yield engine
    engine.dispose()


def _run(engine: Any, **fields: Any) -> int:
    with write_session(engine) as s:
        return int(crud.create_run(s, cfg=RunConfig(**fields)).id or 0)


def _finish(engine: Any, run_id: int, **final: float) -> None:
    with write_session(engine) as s:
        assert crud.set_status(s, run_id=run_id, status=RunStatus.succeeded, final=final) is not None


def _list(engine: Any, **query: Any) -> tuple[list[int], int]:
    with engine.connect() as conn:
        got = json.loads(crud.list_runs_json(conn, **query))
    with read_session(engine) as s:  # the ORM list takes the same conditions
        rows, count = crud.list_runs(s, **{k: v for k, v in query.items() if k != "config"})
    assert [r["id"] for r in got["data"]] == [r.id for r in rows] and got["count"] == count
    return [r["id"] for r in got["data"]], got["count"]


# --- runs ------------------------------------------------------------------------------------------------
def test_runs_are_stored_filtered_by_columns_and_config_fields_and_paged(engine: Any) -> None:
    a = _run(engine, name="Alpha one", group="g", seed=0, a2c={"lr": 0.001})
    b = _run(
        engine,
        name="beta",
        group="g",
        seed=1,
        input="perceived",
        perception={"n": 8, "m": 6, "omega": 0.5},
        a2c={"lr": 0.003},
    )
    c = _run(engine, name="gamma ALPHA", group="h", seed=2, env={"name": "reach_obstacle"}, a2c={"lr": 0.002})
    _finish(engine, a, **{FINAL_LEN: 4.0})

    assert _list(engine) == ([c, b, a], 3)
    assert _list(engine, descending=False, limit=2) == ([a, b], 3)
    assert _list(engine, descending=False, offset=2) == ([c], 3)
    assert _list(engine, status=["succeeded"]) == ([a], 1)
    assert _list(engine, status=["queued"], group="g") == ([b], 1)
    assert _list(engine, env="reach_obstacle") == ([c], 1)
    assert _list(engine, input="perceived", n=8, m=6, omega=0.5) == ([b], 1)
    assert _list(engine, name="alpha")[0] == [c, a]  # a substring, in any case, on both backends
    assert _list(engine, sort="name", descending=False)[0] == [a, b, c]
    # config fields by path, compared as JSON values: a float, an int, a string, a bool, 1 against 1.0
    assert _list(engine, params={"a2c.lr": 0.001}) == ([a], 1)
    assert _list(engine, params={"seed": 1}) == ([b], 1)
    assert _list(engine, params={"env.name": "reach_obstacle"}) == ([c], 1)
    assert _list(engine, params={"perception.omega": 1})[0] == [c, a]  # stored 1.0
    assert _list(engine, params={"use_gp": True})[0] == [c, b, a]
    assert _list(engine, params={"perception.channels[1]": 32})[0] == [c, b, a]
    assert _list(engine, params={"env.name": 5}) == ([], 0)  # another type: no match, no error
    assert _list(engine, params={"a2c.lr": 0.001, "seed": 1}) == ([], 0)

    with engine.connect() as conn:
        one = json.loads(crud.run_json(conn, run_id=a) or "null")
    assert one["final"] == {FINAL_LEN: 4.0} and one["config"]["a2c"]["lr"] == 0.001
    assert (
        one["created_at"].endswith("Z") and one["status"] == "succeeded" and one["cancel_requested"] is False
    )


# --- the queue: leases and retries -----------------------------------------------------------------
def test_the_queue_hands_out_the_oldest_run_once_and_retries_resume(engine: Any) -> None:
    first, second = _run(engine, name="first"), _run(engine, name="second")
    with write_session(engine) as s:
        run = crud.claim_next_run(s, executor="local")
        assert run is not None and run.id == first and run.attempts == 1 and run.status == RunStatus.running
        crud.set_run_token(s, run=run, token_hash="h1")
    with write_session(engine) as s:  # a batch sequence is taken once
        run = crud.get_run(s, run_id=first)
        assert run is not None
        assert [crud.take_batch_seq(s, run=run, seq=q) for q in (1, 1, 2, 2, 1)] == [
            True,
            False,
            True,
            False,
            False,
        ]
    with write_session(engine) as s:
        assert crud.claim_next_run(s, executor="local").id == second  # type: ignore[union-attr]
        assert crud.claim_next_run(s, executor="local") is None
        crud.set_status(s, run_id=first, status=RunStatus.failed, error="boom", only_from=[RunStatus.running])
    with write_session(engine) as s:  # retry: queued again, then attempt 2 with a fresh sequence
        run = crud.get_run(s, run_id=first)
        crud.retry_run(s, run=run)  # type: ignore[arg-type]
    with write_session(engine) as s:
        run = crud.claim_next_run(s, executor="local")
        assert run is not None and run.id == first and run.attempts == 2 and run.error is None
        crud.set_run_token(s, run=run, token_hash="h2")
        assert crud.take_batch_seq(s, run=run, seq=1)
    with write_session(engine) as s:  # a cancel is flagged on a running run; orphans are re-queued
        crud.request_cancel(s, run=crud.get_run(s, run_id=second))  # type: ignore[arg-type]
        assert crud.cancel_flagged(s, run_ids=[first, second]) == [second]
        alive: list[int] = []
        assert crud.interrupt_orphans(s, worker_alive=lambda i: i == first, alive_out=alive) == [second]
        assert alive == [first]
    with read_session(engine) as s:
        assert crud.get_run(s, run_id=second).status == RunStatus.queued  # type: ignore[union-attr]
        assert crud.get_run(s, run_id=first).status == RunStatus.running  # type: ignore[union-attr]


# --- events after an id ------------------------------------------------------------------------------
def test_events_after_an_id_come_in_id_order_with_their_points(engine: Any, tmp_path: Path) -> None:
    run_id = _run(engine, name="events")
    store = SQLStore(engine, run_id, tmp_path)
    with read_session(engine) as s:
        start = crud.last_event_id(s)
    store.write(Batch(metrics=[MetricPoint("loss", 1, 0.5, 10.0), MetricPoint("loss", 2, float("nan"), 11.0)],
                      progress=[ProgressIn(phase="explore", fraction=0.5, message="half")]))  # fmt: skip
    store.write(Batch(episodes=[EpisodeIn(phase="eval", index=0, length=7, success=True, data={"a": 1})]))
    other = _run(engine, name="other")
    with read_session(engine) as s:
        every = crud.events_after(s, after_id=0)
        mine = crud.events_after(s, after_id=start, run_id=run_id)
        page = crud.events_after(s, after_id=0, limit=2)
        later = crud.events_after(s, after_id=every[1].id)
    ids = [e.id for e in every]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert [e.id for e in page] == ids[:2] and [e.id for e in later] == ids[2:]
    assert [e.kind for e in mine] == ["metrics", "progress", "episode"]
    points = json.loads(mine[0].data or "")
    assert points == {"run_id": run_id, "points": [["loss", 1, 0.5, 10.0], ["loss", 2, None, 11.0]]}
    assert every[-1].run_id == other and every[-1].kind == "status"
    # a deleted run's ids are never handed out again
    with write_session(engine) as s:
        crud.delete_run(s, run=crud.get_run(s, run_id=other))  # type: ignore[arg-type]
    assert _run(engine, name="after") > other
    with read_session(engine) as s:
        assert crud.events_after(s, after_id=ids[-1])[0].kind == "deleted"


# --- metric batches with a resume --------------------------------------------------------------------
def test_metric_batches_and_a_resume_leave_each_point_once(engine: Any, tmp_path: Path) -> None:
    run_id = _run(engine, name="metrics")
    store = SQLStore(engine, run_id, tmp_path)
    store.write(
        Batch(metrics=[MetricPoint(k, s, s * 0.1, 100.0 + s) for s in range(1, 11) for k in ("a", "b")])
    )
    assert crud.read_metrics(engine, run_id=run_id)[0]["a"]["steps"] == list(range(1, 11))
    assert store.resume(after=6) == 8  # steps 7-10 of both keys go
    # the resumed attempt redoes step 6 (replace_upto) and goes on
    store.write(
        Batch(metrics=[MetricPoint("a", 6, 6.5, 200.0), MetricPoint("a", 7, 7.5, 201.0)], replace_upto=6)
    )
    series, downsampled = crud.read_metrics(engine, run_id=run_id)
    assert not downsampled and series["a"]["steps"] == [1, 2, 3, 4, 5, 6, 7]
    assert series["a"]["values"][5:] == [6.5, 7.5] and series["b"]["steps"] == [1, 2, 3, 4, 5, 6]
    assert all(
        math.isclose(v, s * 0.1) for s, v in zip(series["b"]["steps"], series["b"]["values"], strict=True)
    )
    cut, _ = crud.read_metrics(engine, run_id=run_id, keys=["a"], since_step=5, max_points=10)
    assert list(cut) == ["a"] and cut["a"]["steps"] == [6, 7]
    strided, down = crud.read_metrics(engine, run_id=run_id, keys=["a"], max_points=3)
    assert down and strided["a"]["steps"][-1] == 7 and len(strided["a"]["steps"]) <= 4
    # the event log holds exactly the table's points
    with read_session(engine) as s:
        logged = [p for e in crud.events_after(s, after_id=0, run_id=run_id) if e.kind == "metrics" and e.data
                  for p in json.loads(e.data)["points"]]  # fmt: skip
        assert crud.metric_keys(s, run_id=run_id) == ["a", "b"]
    table = {(k, s) for k in series for s in series[k]["steps"]}
    assert sorted((p[0], p[1]) for p in logged) == sorted(table)
    with engine.connect() as conn:  # the metrics answer's change mark moves with every write
        before = crud.run_change_mark(conn, run_id=run_id)
    store.write(Batch(metrics=[MetricPoint("a", 8, 1.0, 300.0)]))
    with engine.connect() as conn:
        after = crud.run_change_mark(conn, run_id=run_id)
        assert crud.run_change_mark(conn, run_id=10**9) == (False, None)
    assert before[0] and after[1] > before[1]  # type: ignore[operator]


# --- one server per database ---------------------------------------------------------------------------
def test_a_second_server_on_the_same_database_is_refused(
    make_settings: Any, db_url: str, tmp_path: Path
) -> None:
    first = create_app(make_settings(database_url=db_url, dispatcher=False))
    with pytest.raises(LockHeld, match="already served by .*APRiL Lab server, port"):
        create_app(make_settings(database_url=db_url, dispatcher=False))
    first.state.db_lock.release()
    again = create_app(make_settings(database_url=db_url, dispatcher=False))  # free once released
    again.state.db_lock.release()
    lock = acquire_owner_lock(db_url, make_settings(database_url=db_url).db_path, "test")
    assert lock is not None and lock.held
    lock.release()


# --- the comparison and its key -----------------------------------------------------------------------
def _seed_comparison(engine: Any) -> list[int]:
    ids = []
    for group, n_seeds in (("cmp", 3), ("other", 2)):
        for seed in range(n_seeds):
            run_id = _run(engine, name=f"{group} s{seed}", group=group, seed=seed, input="perceived",
                          perception={"n": 8, "m": 6, "omega": 0.5})  # fmt: skip
            lengths = [3 + seed, 5, 4 + (seed % 2)]
            with write_session(engine) as s:
                crud.add_episodes(s, run_id=run_id, rows=[
                    {"phase": "eval", "index": i, "length": n, "success": n < 5, "data": "{}", "frames_path": None}
                    for i, n in enumerate(lengths)])  # fmt: skip
            _finish(
                engine,
                run_id,
                **{FINAL_LEN: sum(lengths) / 3, FINAL_SUCCESS: 0.5, "final/wall_s": 10.0 + seed},
            )
            ids.append(run_id)
    _run(engine, name="queued", group="cmp")  # not succeeded: not in the table
    return ids


def test_compare_and_csv_read_the_same_on_both_backends(tmp_path: Path, pg_url: str) -> None:
    tables = []
    for url in (f"sqlite:///{tmp_path / 'cmp.db'}", pg_url):
        engine = make_engine(url)
        init_db(engine)
        _seed_comparison(engine)
        with read_session(engine) as s:
            table = compare(s, groups=["cmp", "other"])
            tables.append(
                (table.model_dump(mode="json"), to_csv(table), crud.compare_inputs(s, groups=["cmp"]))
            )
        engine.dispose()
    (sq, sq_csv, sq_in), (pg, pg_csv, pg_in) = tables
    assert sq == pg and sq_csv == pg_csv and sq_in == pg_in
    assert [r["group"] for r in sq["rows"]] == ["cmp", "other"] and sq["rows"][0]["runs"] == [1, 2, 3]
    assert sq["rows"][0]["metrics"][FINAL_LEN]["ci_episodes"] == 3


def test_the_compare_key_changes_with_every_input_the_table_reads(engine: Any) -> None:
    """The key is the inputs the table is computed from (:class:`server.store.crud.CompareInputs`):
    change each stored value the table reads and the key changes, and the cached table is the table
    compare() computes from the database afresh."""
    ids = _seed_comparison(engine)
    cache = CompareCache()

    def key() -> Any:
        with read_session(engine) as s:
            return crud.compare_inputs(s, groups=["cmp"])

    def check_fresh() -> None:
        with read_session(engine) as s:
            assert cache.table(s, groups=["cmp"]) == compare(s, groups=["cmp"])

    run_changes: dict[str, Any] = {
        "group": "moved", "env": "reach_obstacle", "input": "gt", "n": 9, "m": 5, "omega": 0.25, "seed": 7,
        "name": "renamed", "final": json.dumps({FINAL_LEN: 1.0}), "status": RunStatus.failed.value,
    }  # fmt: skip
    read = set(crud.CompareRun._fields)
    assert read == set(run_changes) | {"id"}, "a column the comparison reads has no change below"
    check_fresh()
    R = Run.__table__
    with read_session(engine) as s:
        stored = dict(s.connection().execute(R.select().where(R.c.id == ids[0])).mappings().one())
    for column, value in run_changes.items():  # each change alone, put back after
        before = key()
        for v in (value, stored[column]):
            with write_session(engine) as s:
                s.connection().execute(update(R).where(R.c.id == ids[0]).values({column: v}))
            if v is value:
                assert key() != before, f"changing run.{column} left the compare key as it was"
                check_fresh()
        assert key() == before
    E = Episode.__table__
    for what, change in (
        ("length", update(E).where(E.c.run_id == ids[1], E.c.index == 0).values(length=99)),
        ("index", update(E).where(E.c.run_id == ids[1], E.c.index == 2).values(index=5)),
        ("phase", update(E).where(E.c.run_id == ids[1], E.c.index == 1).values(phase="test")),
        ("a deleted episode", delete(E).where(E.c.run_id == ids[2], E.c.index == 0)),
        ("a deleted run", delete(Run.__table__).where(Run.__table__.c.id == ids[2])),
    ):
        before = key()
        with write_session(engine) as s:
            s.connection().execute(change)
        assert key() != before, f"changing the episodes' {what} left the compare key as it was"
        check_fresh()
    assert cache.misses >= 10


# --- the schema ------------------------------------------------------------------------------------------
def test_the_schema_is_made_once_and_a_second_start_changes_nothing(db_url: str) -> None:
    engine = make_engine(db_url)
    try:
        assert init_db(engine) == 0
        _run(engine, name="kept")
        assert init_db(engine) == 5
        with read_session(engine) as s:
            assert [r.name for r in crud.list_runs(s)[0]] == ["kept"]
    finally:
        engine.dispose()
