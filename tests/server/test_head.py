"""HEAD wherever GET (server.main.HeadAsGet): every GET route of the app answers HEAD with the GET's
status and headers and no body — not 405 — event streams included, which end at once."""

from __future__ import annotations

import re
import time

import httpx
from fastapi.routing import iter_route_contexts

from server.models import RunStatus
from server.store.db import write_session
from tests.support.server import Live

SAME_HEADERS = ("content-type", "content-length", "allow", "content-disposition")


def _get_paths(live: Live) -> list[str]:
    """Every GET route of the app as a concrete path (each parameter 1, a path parameter ``x``)."""
    assert live.app is not None
    paths = []
    for route in iter_route_contexts(live.app.routes):  # the included routers' routes too
        if "GET" in (getattr(route, "methods", None) or ()):
            paths.append(re.sub(r"\{[^}:]+(:path)?\}", lambda m: "x" if m.group(1) else "1", route.path))
    return sorted(set(paths))


def test_every_get_route_answers_head_with_the_gets_headers_and_no_body(live: Live) -> None:
    from server.store import crud

    run_id = live.client.post("/api/runs", json={"name": "one run", "group": "g"}).json()["id"]
    assert run_id == 1
    with write_session(live.app.state.engine) as s:  # type: ignore[union-attr]
        crud.add_metrics(s, run_id=run_id, points=[("k", 1, 0.5, 0.0)])
        crud.set_status(s, run_id=run_id, status=RunStatus.succeeded, final={"final/avg_len": 3.0})
    paths = _get_paths(live)
    assert {"/api/runs", "/api/runs/1", "/api/runs/1/metrics", "/api/compare", "/api/events"} <= set(paths)
    assert len(paths) >= 20, paths
    with httpx.Client(base_url=live.url, timeout=httpx.Timeout(30, read=10)) as client:
        for path in paths:
            with client.stream("GET", path) as got:  # an event stream never ends: its headers only
                streamed = got.headers.get("content-type", "").startswith("text/event-stream")
                body = b"" if streamed else got.read()
            t = time.monotonic()
            head = client.head(path)
            assert head.status_code == got.status_code != 405, (path, head.status_code, got.status_code)
            assert head.content == b"", path
            assert time.monotonic() - t < 5, path  # an event stream's HEAD does not hang
            for name in SAME_HEADERS:
                assert head.headers.get(name) == got.headers.get(name), (path, name)
            if not streamed and "content-length" in got.headers:
                assert int(head.headers["content-length"]) == len(body), path
    assert live.client.head("/api/runs/1").status_code == 200


def test_head_ends_event_streams_and_a_post_only_path_still_refuses_it(live: Live) -> None:
    assert live.app is not None
    hub = live.app.state.hub
    for _ in range(3):
        r = live.client.head("/api/events")
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    deadline = time.monotonic() + 5
    while hub._subs and time.monotonic() < deadline:  # the streams behind the HEADs ended
        time.sleep(0.05)
    assert not hub._subs
    r = live.client.head("/api/runs/cancel")  # POST only (and /api/runs/{run_id} refuses "cancel": 422)
    assert r.status_code in (405, 422)
    r = live.client.request("HEAD", "/api/viewer/show")  # POST only
    assert r.status_code == 405 and "HEAD" not in r.headers["allow"] and "POST" in r.headers["allow"]
    r = live.client.options("/api/runs")
    assert {m.strip() for m in r.headers["allow"].split(",")} == {"GET", "HEAD", "POST", "OPTIONS"}
