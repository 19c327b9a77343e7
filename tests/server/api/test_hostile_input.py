"""Hostile and careless input over real HTTP: never a 5xx, always a 4xx in the documented shape.

Issue 23 found 500s on integers past SQLite's int64, on ``param=`` filters whose value is an object,
a list or whose path is empty, on a sweep grid key through a leaf field, and a config with
``Infinity`` stored as null (its worker then failed with an empty log).
"""

from __future__ import annotations

import json
from typing import Any

import httpx
import pytest

from tests.support.server import Live

BIG = 2**63  # one past SQLite's largest INTEGER
HUGE = 10**30


def _assert_422_shape(r: httpx.Response, field: str | None = None) -> list[dict[str, Any]]:
    """A 422 whose ``detail`` is the documented list of {type, loc, msg, field, reason}."""
    assert r.status_code == 422, (r.status_code, r.text[:500])
    detail = r.json()["detail"]
    assert isinstance(detail, list) and detail, r.text
    for item in detail:
        assert {"type", "loc", "msg", "field", "reason"} <= set(item), item
        assert isinstance(item["loc"], list) and isinstance(item["msg"], str)
    if field is not None:
        assert any(item["field"] == field for item in detail), r.text
    return detail


@pytest.fixture
def run_id(live: Live) -> int:
    r = live.client.post("/api/runs", json={"name": "target"})
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.mark.parametrize("value", [BIG, HUGE, -BIG - 1, 0, -1])
def test_ids_outside_int64_or_below_one_are_422(live: Live, run_id: int, value: int) -> None:
    paths = [
        f"/api/runs/{value}", f"/api/runs/{value}/metrics", f"/api/runs/{value}/metric-keys",
        f"/api/runs/{value}/episodes", f"/api/runs/{value}/artifacts", f"/api/runs/{value}/log",
        f"/api/runs/{run_id}/episodes/{value}", f"/api/runs/{run_id}/episodes/{value}/frames",
    ]  # fmt: skip
    for path in paths:
        _assert_422_shape(live.client.get(path))
    for method, path in [("POST", f"/api/runs/{value}/cancel"), ("POST", f"/api/runs/{value}/retry"),
                         ("DELETE", f"/api/runs/{value}")]:  # fmt: skip
        _assert_422_shape(live.client.request(method, path))


def test_largest_int64_id_is_a_plain_404(live: Live) -> None:
    r = live.client.get(f"/api/runs/{BIG - 1}")
    assert r.status_code == 404 and "not found" in r.json()["detail"]


@pytest.mark.parametrize(
    ("path", "params", "field"),
    [
        ("/api/runs", {"offset": BIG}, "offset"),
        ("/api/runs", {"n": BIG}, "n"),
        ("/api/runs", {"m": -BIG - 5}, "m"),
        ("/api/runs", {"omega": "inf"}, "omega"),
        ("/api/runs", {"omega": "nan"}, "omega"),
        ("/api/compare", {"ids": str(BIG)}, "ids"),
        ("/api/compare", {"ids": "1,-3"}, "ids"),
        ("/api/compare", {"ids": "1,x"}, "ids"),
        ("/api/events", {"since": BIG}, "since"),
    ],
)
def test_oversize_query_integers_are_422(live: Live, path: str, params: dict[str, Any], field: str) -> None:
    _assert_422_shape(live.client.get(path, params=params), field)


def test_oversize_since_step_offset_and_event_id_on_a_run(live: Live, run_id: int) -> None:
    _assert_422_shape(
        live.client.get(f"/api/runs/{run_id}/metrics", params={"since_step": BIG}), "since_step"
    )
    _assert_422_shape(live.client.get(f"/api/runs/{run_id}/episodes", params={"offset": BIG}), "offset")
    assert live.client.get(f"/api/runs/{run_id}/metrics", params={"since_step": BIG - 1}).status_code == 200
    r = live.client.get(f"/api/runs/{run_id}/events", headers={"Last-Event-ID": str(BIG)})
    assert r.status_code == 400 and "Last-Event-ID" in r.json()["detail"]


@pytest.mark.parametrize(
    "param",
    [
        'a2c.lr={"x":1}',
        "a2c.lr=[1,2]",
        "=1",
        " =1",
        "a2c..lr=1",
        "$.a2c=1",
        "a2c.lr[=1",
        "a2c.lr",
        "x" * 5000,
    ],
)
def test_bad_param_filters_are_422_with_a_message(live: Live, param: str) -> None:
    detail = _assert_422_shape(live.client.get("/api/runs", params={"param": param}), "param")
    assert "expected" in detail[0]["msg"] or "compare with" in detail[0]["msg"], detail
    assert len(detail[0]["msg"]) < 400  # the value is not echoed whole


def test_good_param_filters_still_filter(live: Live, run_id: int) -> None:
    live.client.post("/api/runs", json={"name": "other", "a2c": {"lr": 0.01}})
    got = live.client.get("/api/runs", params={"param": "a2c.lr=0.01"}).json()
    assert [r["name"] for r in got["data"]] == ["other"]
    for param in ["name=target", f"seed={BIG}", "seed=1e400", "env.camera.lookat[0]=1.3", "input=null"]:
        r = live.client.get("/api/runs", params={"param": param})
        assert r.status_code in (200, 422), (param, r.text)
    assert live.client.get("/api/runs", params={"param": f"seed={BIG}"}).status_code == 200
    assert [
        r["id"] for r in live.client.get("/api/runs", params={"param": "name=target"}).json()["data"]
    ] == [run_id]


@pytest.mark.parametrize(
    "grid",
    [
        {"perception.omega.x": [1]},
        {"seed.x.y": [1]},
        {"env.camera.lookat.x": [1]},
        {"": [1]},
        {"a2c.alpha": [1e308, "Infinity"]},
    ],
)
def test_bad_sweep_grids_are_422_and_store_nothing(live: Live, grid: dict[str, Any]) -> None:
    before = live.client.get("/api/runs").json()["count"]
    _assert_422_shape(live.client.post("/api/sweeps", json={"grid": grid}))
    assert live.client.get("/api/runs").json()["count"] == before


@pytest.mark.parametrize(
    ("raw", "field"),
    [
        ('{"a2c": {"alpha": Infinity}}', "a2c.alpha"),
        ('{"gp": {"max_std": Infinity}}', "gp.max_std"),
        ('{"a2c": {"lr": NaN}}', "a2c.lr"),
        ('{"perception": {"omega": -Infinity}}', "perception.omega"),
        ('{"env": {"camera": {"lookat": [1, NaN, 1]}}}', "env.camera.lookat.1"),
    ],
)
def test_configs_with_nan_or_infinity_are_refused_at_the_field(live: Live, raw: str, field: str) -> None:
    r = live.client.post("/api/runs", content=raw, headers={"Content-Type": "application/json"})
    detail = _assert_422_shape(r, field)
    assert any("finite" in d["reason"] for d in detail), detail
    assert live.client.get("/api/runs").json()["count"] == 0


def test_sweep_base_with_infinity_is_refused(live: Live) -> None:
    raw = '{"base": {"a2c": {"alpha": Infinity}}, "grid": {"seed": [0, 1]}}'
    r = live.client.post("/api/sweeps", content=raw, headers={"Content-Type": "application/json"})
    _assert_422_shape(r, "base.a2c.alpha")
    assert live.client.get("/api/runs").json()["count"] == 0


def test_echoed_validation_errors_are_capped(live: Live) -> None:
    body = {f"unknown_{i}_" + "k" * 300: i for i in range(2000)}
    r = live.client.post("/api/runs", json=body)
    detail = _assert_422_shape(r)
    assert len(detail) == 21 and detail[-1]["type"] == "too_many_errors", detail[-1]
    assert "1980 more" in detail[-1]["msg"]
    assert len(r.content) < 20_000  # not one error per key, not the keys whole


def test_bodies_over_the_limit_are_413(live: Live) -> None:
    big = json.dumps({"name": "x" * (1 << 20)})
    r = live.client.post("/api/runs", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "APRIL_MAX_BODY_BYTES" in r.json()["detail"]

    def chunks() -> Any:  # no Content-Length: the limit is counted as the body arrives
        for _ in range(40):
            yield b" " * 65536

    r = live.client.post("/api/runs", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413, r.text[:300]
    assert live.client.get("/api/runs").json()["count"] == 0
    assert live.client.get("/api/health").status_code == 200  # the server is fine afterwards


def test_metric_values_null_is_in_the_schema(live: Live) -> None:
    schema = live.client.get("/api/openapi.json").json()
    values = schema["components"]["schemas"]["MetricSeries"]["properties"]["values"]
    assert {"type": "null"} in values["items"]["anyOf"], values
    get_run = schema["paths"]["/api/runs/{run_id}"]["get"]
    assert {"404", "422"} <= set(get_run["responses"]), get_run["responses"].keys()
    run_id_param = next(p for p in get_run["parameters"] if p["name"] == "run_id")
    assert run_id_param["schema"]["maximum"] == 2**63 - 1


@pytest.mark.parametrize(
    ("path", "body", "field"),
    [
        ("/api/estimate", {"resources": {"gpus": "1"}}, "resources.gpus"),
        ("/api/estimate", {"resources": {"gpus": True}}, "resources.gpus"),
        ("/api/runs", {"seed": "3"}, "seed"),
        ("/api/runs", {"perception": {"finetune": "yes"}}, "perception.finetune"),
        ("/api/runs", {"name": "a\u0000b"}, "name"),
        ("/api/runs", {"name": "two\nlines"}, "name"),
    ],
)
def test_a_value_of_another_json_type_is_422(live: Live, path: str, body: dict[str, Any], field: str) -> None:
    """Issue 35: the schema says number / boolean / printable text, so a string for a number, a
    boolean for a number, a string for a boolean and a NUL or newline in a name are refused (pydantic
    alone coerces the first three and took the NUL), and nothing is stored."""
    before = live.client.get("/api/runs", params={"limit": 1}).json()["count"]
    _assert_422_shape(live.client.post(path, json=body), field)
    assert live.client.get("/api/runs", params={"limit": 1}).json()["count"] == before


def test_the_schema_says_what_the_compare_ids_runs_param_and_cancel_take(live: Live, run_id: int) -> None:
    """Issue 35: the schema and the validation agree. ``ids`` items match the documented pattern
    (int() also took "1_0", "+3" and other scripts' digits); ``param`` items are ``path=…``; a
    cancel body names ids or a group."""
    schema = live.client.get("/api/openapi.json").json()
    params = {p["name"]: p for p in schema["paths"]["/api/compare"]["get"]["parameters"]}
    assert "pattern" in params["ids"]["schema"]["items"]
    params = {p["name"]: p for p in schema["paths"]["/api/runs"]["get"]["parameters"]}
    assert params["param"]["schema"]["items"]["pattern"].endswith("=")
    for bad in ("1_0", "+3", "٣", "03", "1;2"):
        _assert_422_shape(live.client.get("/api/compare", params={"ids": bad}), "ids")
    assert live.client.get("/api/compare", params={"ids": f" {run_id} ,, "}).status_code == 200
    cancel = schema["components"]["schemas"]["CancelMany"]
    assert {tuple(b["required"]) for b in cancel["anyOf"]} == {("ids",), ("group",)}
    _assert_422_shape(live.client.post("/api/runs/cancel", json={}), "ids")
