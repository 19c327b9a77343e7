"""Runs through real HTTP: validation (422 with field and reason), 404s, filters, cancel, retry, delete."""

from __future__ import annotations

from typing import Any

import pytest

from tests.support.server import Live

BAD_CONFIGS: list[tuple[dict[str, Any], str, str]] = [
    ({"perception": {"n": 4, "m": 6}}, "perception.m", "m (6) must not exceed n (4)"),
    ({"perception": {"omega": -0.5}}, "perception.omega", "greater than or equal to 0"),
    ({"env": {"name": "cartpole"}}, "env.name", "'reach' or 'reach_obstacle'"),
    ({"budget": {"iterations": 10**9}}, "budget.iterations", "less than or equal to 100000"),
    ({"budget": {"eval_episodes": 0}}, "budget.eval_episodes", "greater than or equal to 1"),
    ({"seed": "zero"}, "seed", "valid integer"),
    ({"a2c": {"gamma": [0.9]}}, "a2c.gamma", "valid number"),
    ({"perception": {"nn": 6}}, "perception.nn", "Extra inputs are not permitted"),
    # issue 34: monitoring never reads the test resets (10000-10099, april.splits)
    ({"budget": {"monitor_seed": 10_050}}, "budget.monitor_seed", "reach into the test resets"),
]


@pytest.mark.parametrize(("body", "field", "reason"), BAD_CONFIGS)
def test_invalid_config_is_422_with_field_and_reason_and_not_stored(
    live: Live, body: dict[str, Any], field: str, reason: str
) -> None:
    r = live.client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    errors = r.json()["detail"]
    assert any(e["field"] == field and reason in e["reason"] for e in errors), errors
    assert live.client.get("/api/runs").json()["count"] == 0


def test_create_read_list_filter_sort_page(live: Live) -> None:
    made = []
    for seed, (inp, omega) in enumerate(
        [("gt", 1.0), ("perceived", 0.5), ("perceived", 1.0), ("perceived", 0.5)]
    ):
        body = {"name": f"r{seed}", "seed": seed, "input": inp, "group": "g1" if seed < 3 else "g2",
                "perception": {"omega": omega}}  # fmt: skip
        r = live.client.post("/api/runs", json=body)
        assert r.status_code == 201, r.text
        made.append(r.json())
    assert made[1]["status"] == "queued" and made[1]["omega"] == 0.5 and made[1]["config"]["seed"] == 1
    assert made[0]["n"] is None  # perception fields are not a ground-truth run's identity
    one = live.client.get(f"/api/runs/{made[2]['id']}").json()
    assert one["config"]["perception"]["omega"] == 1.0

    def ids(**params: Any) -> list[int]:
        r = live.client.get("/api/runs", params=params)
        assert r.status_code == 200, r.text
        return [run["id"] for run in r.json()["data"]]

    a, b, c, d = (m["id"] for m in made)
    assert ids() == [d, c, b, a]
    assert ids(omega=0.5) == [d, b]
    assert ids(omega=0.5, group="g1") == [b]
    assert ids(input="gt") == [a]
    assert ids(param="perception.omega=1.0", input="perceived") == [c]
    assert ids(sort="seed", order="asc") == [a, b, c, d]
    assert ids(sort="seed", order="asc", offset=1, limit=2) == [b, c]
    assert ids(status="running") == []
    assert live.client.get("/api/runs", params={"limit": 2}).json()["count"] == 4
    assert live.client.get("/api/runs", params={"sort": "nope"}).status_code == 422


def test_listed_runs_equal_their_detail(live: Live) -> None:
    from server.models import RunStatus
    from server.store import crud
    from server.store.db import make_engine, write_session

    a = live.client.post("/api/runs", json={"name": "plain"}).json()
    b = live.client.post("/api/runs", json={"name": "done", "input": "perceived"}).json()
    with write_session(make_engine(live.settings.database_url)) as s:
        crud.set_status(s, run_id=b["id"], status=RunStatus.succeeded,
                        final={"final/avg_len": 4.5, "final/success": float("nan")})  # fmt: skip
    listed = {r["id"]: r for r in live.client.get("/api/runs").json()["data"]}
    for run in (a, b):
        assert listed[run["id"]] == live.client.get(f"/api/runs/{run['id']}").json()
    assert listed[b["id"]]["final"] == {"final/avg_len": 4.5, "final/success": None}
    assert listed[b["id"]]["finished_at"].endswith("Z") and listed[a["id"]]["finished_at"] is None
    # config=false: the same items with config null (the Runs table's 500-run list), far fewer bytes
    full = live.client.get("/api/runs")
    lean = live.client.get("/api/runs", params={"config": "false"})
    assert lean.status_code == 200 and lean.json()["count"] == 2
    for item in lean.json()["data"]:
        assert item["config"] is None
        assert item == {**listed[item["id"]], "config": None}
    assert len(lean.content) < len(full.content) / 2
    assert live.client.get("/api/runs", params={"config": "nope"}).status_code == 422


def test_unknown_ids_are_404(live: Live) -> None:
    for method, path in [("get", "/api/runs/42"), ("post", "/api/runs/42/cancel"), ("post", "/api/runs/42/retry"),
                         ("delete", "/api/runs/42"), ("get", "/api/runs/42/metrics"),
                         ("get", "/api/runs/42/episodes"), ("get", "/api/runs/42/artifacts/policy.pt"),
                         ("get", "/api/runs/42/events")]:  # fmt: skip
        r = live.client.request(method, path)
        assert r.status_code == 404, (method, path, r.text)
        assert "run 42 not found" in r.json()["detail"]


def test_cancel_queued_then_retry_then_delete(live: Live) -> None:
    run = live.client.post("/api/runs", json={"name": "c"}).json()
    r = live.client.post(f"/api/runs/{run['id']}/cancel")
    assert r.status_code == 200 and r.json()["status"] == "cancelled"
    assert live.client.post(f"/api/runs/{run['id']}/cancel").status_code == 409
    r = live.client.post(f"/api/runs/{run['id']}/retry")
    assert r.status_code == 200 and r.json()["status"] == "queued"
    assert live.client.post(f"/api/runs/{run['id']}/retry").status_code == 409
    run_dir = live.settings.run_dir(run["id"])
    run_dir.mkdir(parents=True)
    (run_dir / "policy.pt").write_bytes(b"x")
    assert live.client.delete(f"/api/runs/{run['id']}").status_code == 204
    assert live.client.get(f"/api/runs/{run['id']}").status_code == 404
    assert not run_dir.exists()


def test_cancel_many_by_ids_and_by_group(live: Live) -> None:
    ids = [live.client.post("/api/runs", json={"name": f"b{i}", "group": "bulk" if i < 3 else "other"}).json()["id"]
           for i in range(5)]  # fmt: skip
    assert live.client.post(f"/api/runs/{ids[0]}/cancel").status_code == 200  # already ended: skipped below
    r = live.client.post("/api/runs/cancel", json={"group": "bulk"})
    assert r.status_code == 200, r.text
    assert r.json() == {"cancelled": ids[1:3], "skipped": ids[:1]}
    r = live.client.post("/api/runs/cancel", json={"ids": [ids[3]]})
    assert r.json() == {"cancelled": [ids[3]], "skipped": []}
    status = {x["id"]: x["status"] for x in live.client.get("/api/runs").json()["data"]}
    assert [status[i] for i in ids] == ["cancelled"] * 4 + ["queued"]  # the other group's last run untouched
    empty = live.client.post("/api/runs/cancel", json={})
    assert empty.status_code == 422 and empty.json()["detail"][0]["field"] == "ids"
    assert live.client.post("/api/runs/cancel", json={"group": "nobody"}).status_code == 404
    assert live.client.post("/api/runs/cancel", json={"ids": [2**63]}).status_code == 422
