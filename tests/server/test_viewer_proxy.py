"""The 3-D viewer through the dashboard's port (``/viewer``): viser's page and websocket proxied over
real HTTP, behind the same token as the API; viser itself only on loopback."""

from __future__ import annotations

import asyncio
from collections.abc import Callable

import httpx
import pytest
import viser
import websockets
from websockets.asyncio.client import connect

from server.settings import Settings
from tests.support.server import ThreadServer, free_port

PROTOCOL = f"viser-v{viser.__version__}"


async def _first_messages(url: str, headers: dict[str, str], count: int = 1) -> list[bytes | str]:
    """The first ``count`` messages viser sends a new client (it batches its scene into windows)."""
    async with connect(url, subprotocols=[PROTOCOL], additional_headers=headers, max_size=None) as ws:  # type: ignore[list-item]
        assert ws.subprotocol == PROTOCOL  # viser's choice, passed back through the proxy
        return [await asyncio.wait_for(ws.recv(), 20) for _ in range(count)]


def test_viewer_page_and_websocket_through_the_dashboard(make_settings: Callable[..., Settings]) -> None:
    settings = make_settings(dispatcher=False, viewer=True, viser_port=free_port())
    server = ThreadServer(settings)
    with server as lv:
        info = lv.client.get("/api/viewer").json()
        assert info["available"] and info["url"] == f"{lv.url}/viewer", info
        assert info["direct_url"] == f"http://127.0.0.1:{info['port']}"
        # viser's own port answers only the proxy's per-process secret header
        bare = httpx.get(f"{info['direct_url']}/", timeout=10)
        assert bare.status_code == 403 and b"<html" not in bare.content.lower(), (
            bare.status_code,
            bare.text[:200],
        )
        secret = dict(server.server.config.app.state.viewer.headers)
        assert secret
        direct = httpx.get(f"{info['direct_url']}/", headers=secret, timeout=10)
        page = lv.client.get(f"{info['url']}/", params={"run": 3})
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        assert page.content == direct.content and b"<html" in page.content.lower()
        r = lv.client.get("/viewer", params={"run": 3, "episode": 7}, follow_redirects=False)
        assert r.status_code == 307 and r.headers["location"] == "/viewer/?run=3&episode=7"
        assert lv.client.get("/viewer/no-such-file.js").status_code == 404
        ws_url = info["url"].replace("http://", "ws://")
        # a viewer session's panel (run pickers...) arrives as viser's binary message windows
        messages = asyncio.run(_first_messages(ws_url, {}))
        assert all(isinstance(m, bytes) for m in messages) and sum(map(len, messages)) > 500


def test_viewer_proxy_needs_the_token_and_says_when_the_viewer_is_off(
    make_settings: Callable[..., Settings],
) -> None:
    settings = make_settings(
        dispatcher=False, viewer=True, viser_port=free_port(), token="s3cret-token-0123456789"
    )
    with ThreadServer(settings) as lv, httpx.Client(base_url=lv.url, timeout=10) as anon:
        assert anon.get("/viewer/").status_code == 401
        assert lv.client.get("/viewer/").status_code == 200  # with the token
        ws_url = lv.url.replace("http://", "ws://") + "/viewer"
        with pytest.raises(websockets.exceptions.WebSocketException):
            asyncio.run(_first_messages(ws_url, {}))
        assert asyncio.run(_first_messages(ws_url, {"Authorization": "Bearer s3cret-token-0123456789"}))
    with ThreadServer(make_settings(dispatcher=False)) as lv:  # viewer off: 503 with the reason
        r = lv.client.get("/viewer/")
        assert r.status_code == 503 and "APRIL_VIEWER=false" in r.json()["detail"]
