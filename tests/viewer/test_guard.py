"""viser's own port (issue 23): bound to loopback, and it answers only the dashboard's proxy (the
per-process secret header), so a page or process reaching the port directly gets a 403 while the
proxied viewer (same token as the page) works."""

from __future__ import annotations

import httpx
import pytest
import viser
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from benchmarks.viewer_demo import DemoDB, serve_dashboard
from benchmarks.viser_client import ViserWsClient
from server.viewer.app import SECRET_HEADER
from tests.support import viewer as fixtures

api_dashboard, live_demo = fixtures.api_dashboard, fixtures.live_demo  # the fixtures this module uses


def test_viser_port_refuses_http_and_websocket_without_the_secret(api_dashboard) -> None:
    v = api_dashboard.state.viewer
    assert v.app.host == "127.0.0.1" and v.url.startswith("http://127.0.0.1:")
    r = httpx.get(f"{v.url}/")
    assert r.status_code == 403 and "/viewer/" in r.text
    assert httpx.get(f"{v.url}/", headers={SECRET_HEADER: "wrong"}).status_code == 403
    with pytest.raises(InvalidStatus) as e:
        connect(f"ws://127.0.0.1:{v.port}/", subprotocols=[f"viser-v{viser.__version__}"], open_timeout=10)
    assert e.value.response.status_code == 403
    ok = httpx.get(f"{v.url}/", headers=v.headers)
    assert ok.status_code == 200 and "<html" in ok.text.lower()
    with ViserWsClient(v.url, headers=v.headers, search="?run=1") as c:  # the secret opens the socket
        c.wait_for(lambda: any(g.label == "run" for g in c.gui.values()), timeout=30, what="the panel")


def test_the_proxy_reaches_the_viewer_and_keeps_the_token(tmp_path) -> None:
    token = "t" * 32
    empty = DemoDB(f"sqlite:///{tmp_path / 'experiments.db'}", tmp_path / "artifacts", 0, 0, {})
    with serve_dashboard(empty, token=token) as app:
        assert httpx.get(f"{app.url}/viewer/").status_code == 401  # the dashboard's token, as every route
        page = httpx.get(f"{app.url}/viewer/", headers={"Authorization": f"Bearer {token}"})
        assert page.status_code == 200 and "<html" in page.text.lower()
        assert httpx.get(f"{app.state.viewer.url}/").status_code == 403  # and viser's port stays closed
