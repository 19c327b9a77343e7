"""The read routes the dashboard polls (issue 23), built as text from plain SQL and, for a run's
metrics, memoised (server/api/cache.py): a write is always seen by the next read — never a stale
answer — and the text is what the ORM and pydantic path gave."""

from __future__ import annotations

import json
from datetime import UTC, datetime
from typing import Any

import pytest
from sqlalchemy import Engine

from april.config import RunConfig
from server.api.cache import BodyCache, metrics_body
from server.models import RunStatus
from server.store import crud
from server.store.db import make_engine, read_session, write_session
from tests.support.server import Live


@pytest.fixture
def engine(live: Live) -> Engine:
    eng = make_engine(live.settings.database_url)
    yield eng  # type: ignore[misc]
    eng.dispose()


def _direct(engine: Engine, run_id: int, **kw: Any) -> dict[str, Any]:
    """The answer computed from the tables, nothing memoised."""
    series, last, down = crud.read_metrics_json(engine, run_id=run_id, **kw)
    return {"run_id": run_id, "series": json.loads(series), "last_step": last, "downsampled": down}


def _metrics(live: Live, run_id: int, **params: Any) -> dict[str, Any]:
    r = live.client.get(f"/api/runs/{run_id}/metrics", params=params)
    assert r.status_code == 200, r.text
    return r.json()


def test_metrics_are_memoised_and_every_write_is_seen_at_once(live: Live, engine: Engine) -> None:
    bodies: BodyCache = live.app.state.bodies  # type: ignore[union-attr]
    run_id = live.client.post("/api/runs", json={"name": "m"}).json()["id"]
    other = live.client.post("/api/runs", json={"name": "other"}).json()["id"]

    def write(fn: Any, **kw: Any) -> None:
        with write_session(engine) as s:
            fn(s, **kw)

    write(crud.add_metrics, run_id=run_id, points=[("a", s, float(s), 0.0) for s in range(10)])
    first = _metrics(live, run_id)
    assert first == _direct(engine, run_id) and first["last_step"] == 9
    hits = bodies.hits
    assert _metrics(live, run_id) == first and bodies.hits == hits + 1  # served again, unread
    # every kind of write, each read back at once (the one before is memoised when it is read)
    writes = [
        (crud.add_metrics, {"points": [("a", 10, 10.0, 0.0), ("b", 3, 1.0, 0.0)]}),  # new points
        # the same steps with other values (a resumed attempt): the same count, other numbers
        (crud.add_metrics, {"points": [("a", s, -1.0, 0.0) for s in range(5)], "replace_upto": 4}),
        (crud.forget_after, {"after": 6}),  # a resume drops what it will redo
        (crud.add_metrics, {"points": [("a", 7, None, 0.0)]}),  # a NaN, stored as null
    ]
    for fn, kw in writes:
        _metrics(live, run_id)  # memoised before the write
        write(fn, run_id=run_id, **kw)
        got = _metrics(live, run_id)
        assert got == _direct(engine, run_id), fn.__name__
    assert got["series"]["a"]["values"][:5] == [-1.0] * 5 and got["series"]["a"]["steps"][-1] == 7
    # another run's writes leave this one's answer memoised; the parameters are part of the key
    hits = bodies.hits
    write(crud.add_metrics, run_id=other, points=[("a", 1, 1.0, 0.0)])
    assert _metrics(live, run_id) == got and bodies.hits == hits + 1
    for params in ({"keys": "b"}, {"since_step": 5}, {"max_points": 3}, {"keys": "a,b", "max_points": 2}):
        kw = {"keys": params["keys"].split(",")} if "keys" in params else {}
        kw.update({k: v for k, v in params.items() if k != "keys"})
        assert _metrics(live, run_id, **params) == _direct(engine, run_id, **kw), params
    assert _metrics(live, run_id, max_points=3)["downsampled"] is True
    # a deleted run is not found, whatever was memoised
    with write_session(engine) as s:
        crud.delete_run(s, run=crud.get_run(s, run_id=run_id))  # type: ignore[arg-type]
    assert live.client.get(f"/api/runs/{run_id}/metrics").status_code == 404


def test_a_run_without_events_is_read_every_time(live: Live, engine: Engine) -> None:
    """Pruning may take all of a run's events: its change mark is then unknown and nothing is kept."""
    run_id = live.client.post("/api/runs", json={"name": "pruned"}).json()["id"]
    with write_session(engine) as s:
        crud.add_metrics(s, run_id=run_id, points=[("a", 1, 1.0, 0.0)])
        crud.prune_events(s, keep=0)
    cache = BodyCache()
    assert metrics_body(engine, cache, run_id=run_id) is not None and len(cache) == 0
    with write_session(engine) as s:  # written without an event: read anyway
        s.connection().exec_driver_sql("UPDATE metric SET value = 2.0 WHERE run_id = ?", (run_id,))
    body = metrics_body(engine, cache, run_id=run_id)
    assert body is not None and json.loads(body)["series"]["a"]["values"] == [2.0]
    assert metrics_body(engine, cache, run_id=10_000) is None


def test_the_body_cache_is_bounded_by_bytes() -> None:
    cache = BodyCache(max_bytes=100, max_body_bytes=60)
    cache.put("a", b"x" * 50)
    cache.put("b", b"x" * 40)
    cache.put("too big", b"x" * 61)
    assert cache.get("too big") is None and len(cache) == 2
    cache.get("a")  # recent: b goes first
    cache.put("c", b"x" * 30)
    assert cache.get("b") is None and cache.get("a") is not None and cache.get("c") is not None


def test_one_run_and_the_list_are_the_pydantic_answer_and_follow_writes(live: Live, engine: Engine) -> None:
    a = live.client.post("/api/runs", json={"name": "plain é", "group": "g"}).json()["id"]
    b = live.client.post("/api/runs", json={"name": "perceived 50%", "input": "perceived"}).json()["id"]

    def pydantic_answer(run_id: int) -> dict[str, Any]:
        with read_session(engine) as s:
            return crud.to_public(crud.get_run(s, run_id=run_id)).model_dump(mode="json")  # type: ignore[arg-type]

    for _ in range(2):  # before and after each write: the answer follows at once
        for run_id in (a, b):
            assert live.client.get(f"/api/runs/{run_id}").json() == pydantic_answer(run_id)
        listed = {r["id"]: r for r in live.client.get("/api/runs").json()["data"]}
        assert listed == {run_id: pydantic_answer(run_id) for run_id in (a, b)}
        with write_session(engine) as s:
            crud.update_progress(s, run_id=a, phase="train", fraction=1 / 3, message="one third")
            crud.set_status(s, run_id=b, status=RunStatus.succeeded,
                            final={"final/avg_len": 4.25, "final/success": float("inf")})  # fmt: skip
            run = crud.get_run(s, run_id=a)
            assert run is not None
            run.started_at = datetime(2026, 1, 2, 3, 4, 5, tzinfo=UTC)  # no fraction of a second
            s.add(run)
    got = live.client.get(f"/api/runs/{a}").json()
    assert (
        got["progress"] == 1 / 3
        and got["message"] == "one third"
        and got["started_at"] == "2026-01-02T03:04:05Z"
    )
    assert live.client.get(f"/api/runs/{b}").json()["final"] == {"final/avg_len": 4.25, "final/success": None}


@pytest.mark.parametrize(
    "query",
    [
        {}, {"status": ["queued", "succeeded"]}, {"group": "g1"}, {"input": "perceived"}, {"n": 8}, {"m": 5},
        {"omega": 0.5}, {"name": "50%"}, {"name": "run_"}, {"params": {"a2c.lr": 0.002}}, {"status": ["succeeded"]},
        {"params": {"perception.omega": 0.5}, "group": "g2"}, {"sort": "name", "descending": False},
        {"sort": "seed", "offset": 1, "limit": 2}, {"sort": "omega", "descending": True, "limit": 3},
    ],
)  # fmt: skip
def test_the_lists_sql_selects_what_the_orm_query_selects(
    live: Live, engine: Engine, query: dict[str, Any]
) -> None:
    """crud.list_runs_json (plain SQL, the route) and crud.list_runs (the ORM query) agree."""
    with write_session(engine) as s:
        for i, (name, group, inp, omega) in enumerate([
            ("run_1", "g1", "gt", 1.0), ("runx2", "g1", "perceived", 0.5), ("50% run", "g2", "perceived", 0.5),
            ("other", "g2", "perceived", 0.25), ("a", "", "gt", 1.0),
        ]):  # fmt: skip
            cfg = {
                "name": name,
                "group": group,
                "input": inp,
                "seed": 4 - i,
                "perception": {"omega": omega, "n": 8, "m": 5},
                "budget": {"sim_per_iter": 8, "max_sim_episodes": 400},  # m < n learns from the simulator
            }
            if i == 2:
                cfg["a2c"] = {"lr": 0.002}
            run = crud.create_run(s, cfg=RunConfig.model_validate(cfg))
            if i % 2:
                crud.set_status(s, run_id=int(run.id or 0), status=RunStatus.succeeded)
    with read_session(engine) as s:
        orm, count = crud.list_runs(s, **query)
        listed = json.loads(crud.list_runs_json(s, config=False, **query))
    assert [r["id"] for r in listed["data"]] == [r.id for r in orm] and listed["count"] == count


def test_the_compare_json_is_encoded_once_and_follows_writes(live: Live, engine: Engine) -> None:
    from server.compare import compare
    from server.compare_cache import CACHE

    def finished(seed: int, avg_len: float) -> None:
        with write_session(engine) as s:
            run = crud.create_run(s, cfg=RunConfig(name=f"c {seed}", group="json-cmp", seed=seed))
            crud.set_status(s, run_id=int(run.id or 0), status=RunStatus.succeeded,
                            final={"final/avg_len": avg_len, "final/success": 0.5})  # fmt: skip

    def direct() -> dict[str, Any]:
        with read_session(engine) as s:
            return compare(s, groups=["json-cmp"]).model_dump(mode="json")

    finished(0, 3.0)
    finished(1, 4.0)
    one = live.client.get("/api/compare", params={"group": "json-cmp"})
    hits = CACHE.hits
    two = live.client.get("/api/compare", params={"group": "json-cmp"})
    assert one.content == two.content and CACHE.hits == hits + 1 and one.json() == direct()
    finished(2, 9.0)  # a third seed finishes: the next answer has it
    three = live.client.get("/api/compare", params={"group": "json-cmp"})
    assert three.json() == direct() and three.json() != one.json()
    assert len(three.json()["rows"][0]["runs"]) == 3


def test_polled_reads_run_on_the_loop_unless_told_and_answer_the_same(live: Live, engine: Engine) -> None:
    """``APRIL_INLINE_READS`` (default on): the four polled reads run on the event loop's own thread;
    off, in the thread pool; the bytes are the same either way."""
    import asyncio
    import threading
    from types import SimpleNamespace

    from server.api import cache

    run_id = live.client.post("/api/runs", json={"name": "inline", "group": "g-inline"}).json()["id"]
    with write_session(engine) as s:
        crud.add_metrics(s, run_id=run_id, points=[("a", i, float(i), 0.0) for i in range(20)])
    urls = ["/api/runs?config=false", f"/api/runs/{run_id}", f"/api/runs/{run_id}/metrics",
            "/api/compare?group=g-inline"]  # fmt: skip
    settings = live.app.state.settings  # type: ignore[union-attr]
    assert settings.inline_reads
    inline = [live.client.get(u) for u in urls]
    live.app.state.settings = settings.model_copy(update={"inline_reads": False})  # type: ignore[union-attr]
    try:
        threaded = [live.client.get(u) for u in urls]
        request = SimpleNamespace(app=live.app)
        off = asyncio.run(cache.answer(request, threading.get_ident))  # type: ignore[arg-type]
    finally:
        live.app.state.settings = settings  # type: ignore[union-attr]
    on = asyncio.run(cache.answer(request, threading.get_ident))  # type: ignore[arg-type]
    assert [r.status_code for r in inline] == [200] * 4
    assert [r.content for r in inline] == [r.content for r in threaded]
    assert on == threading.get_ident() != off
