"""The comparison table is memoised on its exact inputs (server/compare_cache.py): a repeated request
is served without recomputing the bootstrap, and every change compare() would see — a run finishing,
a renamed run, a deleted one, new final-evaluation episodes — gives the table compare() gives."""

from __future__ import annotations

import json

from april.config import RunConfig
from april.metrics import FINAL_LEN, FINAL_SUCCESS
from server.compare import compare
from server.compare_cache import CACHE, CompareCache
from server.models import Run, RunStatus
from server.store import crud
from server.store.db import make_engine, read_session, write_session
from tests.support.server import Live


def _finished(engine, group: str, seed: int, avg_len: float) -> int:  # type: ignore[no-untyped-def]
    with write_session(engine) as s:
        run = crud.create_run(s, cfg=RunConfig(name=f"{group} {seed}", group=group, seed=seed))
        crud.set_status(s, run_id=run.id or 0, status=RunStatus.succeeded,
                        final={FINAL_LEN: avg_len, FINAL_SUCCESS: 0.5})  # fmt: skip
        return int(run.id or 0)


def _direct(engine, group: str) -> dict:  # type: ignore[no-untyped-def,type-arg]
    with read_session(engine) as s:
        return compare(s, groups=[group]).model_dump(mode="json")


def test_a_repeat_is_a_hit_and_every_change_recomputes(live: Live) -> None:
    engine = make_engine(live.settings.database_url)
    ids = [_finished(engine, "cache", seed, 3.0 + seed) for seed in range(3)]
    cache = CompareCache()

    def cached() -> dict:  # type: ignore[type-arg]
        with read_session(engine) as s:
            return cache.table(s, groups=["cache"]).model_dump(mode="json")

    first = cached()
    assert first == _direct(engine, "cache") and (cache.hits, cache.misses) == (0, 1)
    assert first["rows"][0]["metrics"][FINAL_LEN]["ci_low"] is not None  # the bootstrap ran
    assert cached() == first and (cache.hits, cache.misses) == (1, 1)

    # a fourth seed finishes: a new table, equal to compare()'s
    ids.append(_finished(engine, "cache", 3, 9.0))
    after = cached()
    assert after != first and after == _direct(engine, "cache") and cache.misses == 2
    assert after["rows"][0]["runs"] == ids

    # a rename (the table lists run names), a changed final, a delete, episodes: each recomputes
    def change(sql: str, *args: object) -> None:
        with write_session(engine) as s:
            s.connection().exec_driver_sql(sql, args)

    changes = [
        ("UPDATE run SET name = 'renamed' WHERE id = ?", ids[0]),
        ("UPDATE run SET final = ? WHERE id = ?", json.dumps({FINAL_LEN: 5.5, FINAL_SUCCESS: 1.0}), ids[1]),
        ("DELETE FROM run WHERE id = ?", ids[3]),
    ]
    for sql, *args in changes:
        before = cache.misses
        change(sql, *args)
        assert cached() == _direct(engine, "cache") and cache.misses == before + 1, sql
    with write_session(engine) as s:
        crud.add_episodes(s, run_id=ids[0], rows=[{"phase": "eval", "index": i, "length": 4.0, "success": True,
                                                   "data": "{}"} for i in range(3)])  # fmt: skip
    before = cache.misses
    assert cached() == _direct(engine, "cache") and cache.misses == before + 1
    # a run of another group, or a queued one, changes nothing this table reads: still a hit
    _finished(engine, "other", 0, 1.0)
    with write_session(engine) as s:
        crud.create_run(s, cfg=RunConfig(name="queued", group="cache"))
    hits = cache.hits
    assert cached() == _direct(engine, "cache") and cache.hits == hits + 1
    engine.dispose()


def test_the_route_serves_the_same_table_as_compare(live: Live) -> None:
    engine = make_engine(live.settings.database_url)
    for seed in range(2):
        _finished(engine, "route", seed, 4.0 + seed)
    hits = CACHE.hits
    one = live.client.get("/api/compare", params={"group": "route"})
    two = live.client.get("/api/compare", params={"group": "route"})
    assert one.status_code == two.status_code == 200
    assert one.json() == two.json() == _direct(engine, "route")
    assert CACHE.hits >= hits + 1
    with read_session(engine) as s:
        assert {r.id for r in s.query(Run)} == set(one.json()["rows"][0]["runs"])
    csv_text = live.client.get("/api/compare", params={"group": "route", "format": "csv"}).text
    assert csv_text.splitlines()[0].startswith("group,env,input")
    engine.dispose()
