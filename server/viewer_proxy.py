"""The 3-D viewer behind the dashboard's own port: ``/viewer/`` proxies viser's page and websocket.

viser has no authentication, so the viewer always binds loopback (``server.viewer.app.start_viewer``),
answers only requests carrying its per-process secret header (which this proxy adds), and browsers
reach it through the dashboard instead: same origin as the page that embeds it, the same
token check (:class:`server.auth.TokenMiddleware` covers HTTP and websockets, and the cookie a
``?token=`` page load sets is sent with both), and one port to publish from a container or forward
through an SSH tunnel. ``GET /api/viewer`` gives this proxied URL as ``url``.

viser's page opens its websocket at its own URL without the query (``/viewer/?run=3`` connects to
``ws://…/viewer``), and viser's server answers a websocket on any path; so ``/viewer`` (websocket)
is bridged to viser's websocket and ``/viewer/<path>`` (HTTP GET) to viser's files.
"""

from __future__ import annotations

import asyncio
import logging

import httpx
import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect
from websockets.asyncio.client import connect

log = logging.getLogger(__name__)

router = APIRouter(include_in_schema=False)

PASSED_HEADERS = ("content-type", "content-encoding", "cache-control", "last-modified", "etag")


def _port(app: object) -> int | None:
    handle = getattr(getattr(app, "state", None), "viewer", None)
    return None if handle is None else int(handle.port)


def _secret(app: object) -> dict[str, str]:
    """The header viser's own port asks for (``server.viewer.app``: it refuses every other request)."""
    handle = getattr(getattr(app, "state", None), "viewer", None)
    return dict(getattr(handle, "headers", None) or {})


@router.get("/viewer")
async def viewer_root(request: Request) -> RedirectResponse:
    """``/viewer`` → ``/viewer/`` (the page's relative URLs need the slash), keeping the query."""
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/viewer/{query}", status_code=307)


@router.get("/viewer/{path:path}")
async def viewer_http(path: str, request: Request) -> Response:
    """viser's page and files, fetched from the loopback viewer."""
    port = _port(request.app)
    if port is None:
        why = getattr(request.app.state, "viewer_reason", "not started")
        raise HTTPException(503, detail=f"the 3-D viewer is not running: {why}")
    headers = {"accept-encoding": request.headers.get("accept-encoding", "identity"), **_secret(request.app)}
    async with httpx.AsyncClient(timeout=30) as client:
        upstream = await client.send(
            client.build_request("GET", f"http://127.0.0.1:{port}/{path}", headers=headers), stream=True
        )
        body = b"".join([chunk async for chunk in upstream.aiter_raw()])  # still encoded, as sent
        await upstream.aclose()
    passed = {k: v for k, v in upstream.headers.items() if k.lower() in PASSED_HEADERS}
    return Response(body, status_code=upstream.status_code, headers=passed)


@router.websocket("/viewer")
async def viewer_socket(ws: WebSocket) -> None:
    """One browser tab's viser websocket, bridged message by message to the loopback viewer."""
    port = _port(ws.app)
    if port is None:
        await ws.close(code=1011, reason="the 3-D viewer is not running")
        return
    protocols = list(ws.scope.get("subprotocols") or [])
    try:
        upstream = await connect(
            f"ws://127.0.0.1:{port}/",
            subprotocols=protocols or None,  # type: ignore[arg-type]  # websockets wants its Subprotocol NewType; these are the client's strings
            additional_headers=_secret(ws.app),
            max_size=None,
            compression=None,
            open_timeout=10,
        )
    except (OSError, websockets.exceptions.WebSocketException) as e:
        log.warning("viewer proxy: could not reach the viewer on port %d: %s", port, e)
        await ws.close(code=1011, reason="the 3-D viewer did not answer")
        return
    await ws.accept(subprotocol=upstream.subprotocol)

    async def to_browser() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await ws.send_bytes(message)
            else:
                await ws.send_text(message)

    async def to_viewer() -> None:
        while True:
            message = await ws.receive()
            if message["type"] == "websocket.disconnect":
                return
            if message.get("bytes") is not None:
                await upstream.send(message["bytes"])
            elif message.get("text") is not None:
                await upstream.send(message["text"])

    tasks = [asyncio.create_task(to_browser()), asyncio.create_task(to_viewer())]
    try:
        done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for t in pending:
            t.cancel()
        for t in done:
            exc = t.exception()
            if exc is not None and not isinstance(
                exc, WebSocketDisconnect | websockets.exceptions.ConnectionClosed | RuntimeError
            ):
                log.warning("viewer proxy: connection ended with %r", exc)
    finally:
        for t in tasks:
            t.cancel()
        await upstream.close()
        try:
            await ws.close()
        except (RuntimeError, WebSocketDisconnect):  # already closed by the browser
            pass
