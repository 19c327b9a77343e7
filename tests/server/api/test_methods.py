"""OPTIONS and wrong methods (issue 23): every path of the live OpenAPI schema answers ``OPTIONS``
with 204 and an ``Allow`` that lists exactly its documented methods (plus OPTIONS), and any other
method with 405, the same ``Allow`` and a message naming what is allowed: also when the built web
UI is mounted at ``/`` (whose file server would otherwise take the request and answer 404)."""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from server.settings import Settings
from tests.support.server import Live, ThreadServer

METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


@pytest.fixture(params=["api-only", "with-web-ui"])
def server(
    request: pytest.FixtureRequest, make_settings: Callable[..., Settings], tmp_path: Path
) -> Iterator[Live]:
    web = tmp_path / "web-dist"
    if request.param == "with-web-ui":  # a real built-UI folder: the SPA file mount at / is active
        web.mkdir()
        (web / "index.html").write_text("<!doctype html><title>APRiL Lab</title>")
    with ThreadServer(make_settings(dispatcher=False, web_dist=web)) as lv:
        lv.client.post("/api/runs", json={"name": "one run"}).raise_for_status()
        yield lv


def _documented(live: Live) -> dict[str, set[str]]:
    """Concrete path (every parameter 1) → the documented methods of every schema path it matches, an
    integer path parameter matching digits only (issue 35: ``/api/runs/cancel`` is no
    ``/api/runs/{run_id}``, so its ``Allow`` is POST alone, not GET and DELETE too), upper case."""
    paths = live.client.get("/api/openapi.json").json()["paths"]
    templates = []
    for p, ops in paths.items():
        types = {q["name"]: q.get("schema", {}).get("type") for op in ops.values() for q in op.get("parameters", [])
                 if q.get("in") == "path"}  # fmt: skip
        rx = re.sub(r"\\\{([^}]+)\\\}", lambda m, t=types: r"\d+" if t.get(m.group(1)) == "integer" else "[^/]+",
                    re.escape(p))  # fmt: skip
        templates.append((re.compile(rx + "$"), {m.upper() for m in ops}))
    concrete = [re.sub(r"\{[^}]+\}", "1", p) for p in paths]
    return {c: set().union(*(ms for rx, ms in templates if rx.match(c))) for c in concrete}


def _allow(value: str) -> set[str]:
    return {m.strip() for m in value.split(",")}


def test_options_and_wrong_methods_name_every_documented_method(server: Live) -> None:
    documented = _documented(server)
    assert documented["/api/runs"] == {"GET", "POST"}  # two routes, one path: both in Allow
    assert documented["/api/runs/cancel"] == {"POST"}  # not /api/runs/{run_id}'s GET and DELETE
    checked = 0
    for path, methods in documented.items():
        methods = methods | ({"HEAD"} if "GET" in methods else set())  # HEAD wherever GET (HeadAsGet)
        r = server.client.options(path)
        assert r.status_code == 204, (path, r.status_code, r.text[:300])
        assert _allow(r.headers["allow"]) == methods | {"OPTIONS"}, (path, r.headers["allow"])
        for method in sorted(set(METHODS) - methods):
            r = server.client.request(method, path)
            assert r.status_code == 405, (method, path, r.status_code, r.text[:300])
            assert _allow(r.headers["allow"]) == methods | {"OPTIONS"}, (method, path, r.headers["allow"])
            if method != "HEAD":  # a HEAD answer has no body
                detail = r.json()["detail"]
                assert detail.startswith(f"{method} is not allowed on {path}; allowed: "), detail
            checked += 1
    assert len(documented) >= 15 and checked >= 50, (len(documented), checked)


def test_a_path_nothing_answers_is_404_for_every_method(server: Live) -> None:
    for method in ("GET", "POST", "OPTIONS", "DELETE"):
        r = server.client.request(method, "/api/no-such-route")
        assert r.status_code == 404, (method, r.status_code)
        assert "allow" not in r.headers
    # a missing resource on a real route stays a 404 that says which
    r = server.client.get("/api/runs/999")
    assert r.status_code == 404 and "999" in r.json()["detail"]


def test_the_web_ui_answers_get_and_head_only(make_settings: Callable[..., Settings], tmp_path: Path) -> None:
    web = tmp_path / "web-dist"
    web.mkdir()
    (web / "index.html").write_text("<!doctype html><title>APRiL Lab</title>")
    with ThreadServer(make_settings(dispatcher=False, web_dist=web)) as lv:
        assert lv.client.get("/").status_code == 200 and lv.client.head("/").status_code == 200
        r = lv.client.options("/")
        assert r.status_code == 204 and _allow(r.headers["allow"]) == {"GET", "HEAD", "OPTIONS"}
        r = lv.client.post("/", json={})
        assert r.status_code == 405 and _allow(r.headers["allow"]) == {"GET", "HEAD", "OPTIONS"}
