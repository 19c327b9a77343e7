"""Health, config schema, viewer info, the web UI mount, the token and CORS."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import httpx
import pytest

from server.main import create_app
from server.settings import Settings
from tests.support.server import Live, ThreadServer


def test_health_schema_and_viewer_info(live: Live) -> None:
    assert live.client.get("/api/health").json()["status"] == "ok"
    schema = live.client.get("/api/config/schema").json()
    assert schema["title"] == "RunConfig"
    omega = schema["$defs"]["PerceptionConfig"]["properties"]["omega"]
    assert omega["default"] == 1.0 and omega["minimum"] == 0.0
    assert live.client.get("/api/config/defaults").json()["perception"]["n"] == 6
    viewer = live.client.get("/api/viewer").json()
    assert viewer == {
        "available": False,
        "port": None,
        "url": None,
        "direct_url": None,
        "reason": "disabled (APRIL_VIEWER=false)",
    }
    paths = live.client.get("/api/openapi.json").json()["paths"]
    assert {"/api/runs", "/api/sweeps", "/api/compare", "/api/events", "/api/runs/{run_id}/metrics"} <= set(
        paths
    )


def test_web_dist_is_served_with_index_fallback(
    make_settings: Callable[..., Settings], tmp_path: Path
) -> None:
    dist = tmp_path / "dist"
    (dist / "assets").mkdir(parents=True)
    (dist / "index.html").write_text("<html>april</html>")
    (dist / "assets" / "app.js").write_text("console.log(1)")
    with ThreadServer(make_settings(dispatcher=False, web_dist=dist)) as lv:
        assert lv.client.get("/").text == "<html>april</html>"
        assert lv.client.get("/assets/app.js").text == "console.log(1)"
        assert lv.client.get("/runs/12/metrics").text == "<html>april</html>"  # a client-side route
        assert lv.client.get("/api/health").json()["status"] == "ok"
        assert lv.client.get("/api/nope").status_code == 404


def test_token_required_everywhere_but_health(make_settings: Callable[..., Settings]) -> None:
    settings = make_settings(dispatcher=False, token="s3cret-token-0123456789")
    with ThreadServer(settings) as lv, httpx.Client(base_url=lv.url, timeout=10) as anon:
        assert anon.get("/api/health").status_code == 200
        for path in ["/api/runs", "/api/compare", "/api/presets", "/api/openapi.json", "/api/events", "/"]:
            r = anon.get(path)
            assert r.status_code == 401, path
            assert "APRIL_TOKEN" in r.json()["detail"]
        assert anon.post("/api/runs", json={}).status_code == 401
        assert anon.get("/api/runs", headers={"Authorization": "Bearer wrong"}).status_code == 401
        assert lv.client.get("/api/runs").status_code == 200  # Bearer header
        assert anon.get("/api/runs", headers={"X-April-Token": "s3cret-token-0123456789"}).status_code == 200
        # a query token is a credential only where no header can be sent: not on an API call
        assert anon.get("/api/runs", params={"token": "s3cret-token-0123456789"}).status_code == 401
        r = anon.get("/", params={"token": "s3cret-token-0123456789"})  # a page load sets the cookie
        assert r.status_code != 401 and "april_token=s3cret-token-0123456789" in r.headers["set-cookie"]
        assert anon.get("/api/runs").status_code == 200  # the cookie now rides along
        anon.cookies.clear()
        assert anon.get("/", params={"token": "nope"}).status_code == 401


def test_non_loopback_host_without_token_is_refused(make_settings: Callable[..., Settings]) -> None:
    with pytest.raises(ValueError, match="APRIL_TOKEN"):
        create_app(make_settings(host="0.0.0.0"))
    assert make_settings(host="0.0.0.0", token="t" * 16).loopback is False
    assert make_settings(host="::1").loopback and make_settings(host="localhost").loopback


def test_cors_off_unless_configured(make_settings: Callable[..., Settings]) -> None:
    origin = {"Origin": "http://evil.example"}
    with ThreadServer(make_settings(dispatcher=False)) as lv:
        assert "access-control-allow-origin" not in lv.client.get("/api/health", headers=origin).headers
    allowed = {"Origin": "http://localhost:5173"}
    with ThreadServer(make_settings(dispatcher=False, cors_origins=["http://localhost:5173"])) as lv:
        r = lv.client.get("/api/health", headers=allowed)
        assert r.headers["access-control-allow-origin"] == "http://localhost:5173"
        assert "access-control-allow-origin" not in lv.client.get("/api/health", headers=origin).headers


def test_fastapis_usual_schema_and_docs_paths_redirect_under_api(
    make_settings: Callable[..., Settings], tmp_path: Path
) -> None:
    """Issue 35: ``GET /openapi.json`` answered the web page (the UI's index fallback); it and
    ``/docs`` now redirect to where they are, ``/api/openapi.json`` and ``/api/docs``."""
    dist = tmp_path / "dist"
    dist.mkdir()
    (dist / "index.html").write_text("<html>april</html>")
    with ThreadServer(make_settings(dispatcher=False, web_dist=dist)) as lv:
        for old, new in (("/openapi.json", "/api/openapi.json"), ("/docs", "/api/docs")):
            r = lv.client.get(old, follow_redirects=False)
            assert r.status_code == 308 and r.headers["location"] == new, (old, r.status_code, r.headers)
        schema = lv.client.get("/openapi.json", follow_redirects=True)
        assert schema.status_code == 200 and "paths" in schema.json()
        assert "/openapi.json" not in schema.json()["paths"]  # not documented as an API route
