"""Safe by default on loopback: Host allow-list, Origin check, loopback clients only without a token,
security headers, a token never logged and long enough, and the same rules on every start path."""

from __future__ import annotations

import asyncio
import base64
import hashlib
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
import websockets
from pydantic import ValidationError
from websockets.asyncio.client import connect

from server.main import create_app
from server.settings import REPO_ROOT, Settings
from tests.support.server import Live, ServerProcess, ThreadServer, free_port

EVIL = "http://evil.example"


def test_foreign_host_header_is_refused(live: Live) -> None:
    port = live.settings.port
    for host in ["evil.example", f"evil.example:{port}", "192.168.1.5", "attacker.localhost.evil.example"]:
        r = live.client.get("/api/runs", headers={"Host": host})
        assert r.status_code == 400 and "APRIL_ALLOWED_HOSTS" in r.json()["detail"], (host, r.text)
        assert live.client.post("/api/runs", json={}, headers={"Host": host}).status_code == 400
    for host in [f"127.0.0.1:{port}", f"localhost:{port}", "localhost", f"[::1]:{port}", "app.localhost"]:
        assert live.client.get("/api/health", headers={"Host": host}).status_code == 200, host
    assert live.client.get("/api/runs").json()["count"] == 0  # the refused POSTs stored nothing


def test_allowed_hosts_are_configurable(make_settings: Callable[..., Settings]) -> None:
    with ThreadServer(make_settings(dispatcher=False, allowed_hosts=["lab.example"])) as lv:
        assert lv.client.get("/api/health", headers={"Host": "lab.example:8000"}).status_code == 200
        assert lv.client.get("/api/health", headers={"Host": "evil.example"}).status_code == 400


def test_cross_site_state_changes_are_refused(live: Live) -> None:
    run = live.client.post("/api/runs", json={"name": "victim"}).json()
    # What a form on another site posts: its Origin, a form content type, no body the route needs.
    form = {"Origin": EVIL, "Content-Type": "application/x-www-form-urlencoded"}
    for method, path in [("POST", f"/api/runs/{run['id']}/cancel"), ("DELETE", f"/api/runs/{run['id']}"),
                         ("POST", "/api/runs"), ("POST", "/api/sweeps")]:  # fmt: skip
        r = live.client.request(method, path, headers=form, content=b"a=1")
        assert r.status_code == 403 and "Origin" in r.json()["detail"], (method, path, r.text)
    r = live.client.post(f"/api/runs/{run['id']}/cancel", headers={"Origin": "null"})
    assert r.status_code == 403
    assert live.client.get(f"/api/runs/{run['id']}").json()["status"] == "queued"  # nothing happened
    assert live.client.get("/api/runs").json()["count"] == 1
    assert live.client.get("/api/runs", headers={"Origin": EVIL}).status_code == 200  # reads: CORS decides
    # The dashboard's own page (same origin) and scripts without an Origin still work.
    same = {"Origin": live.url}
    assert live.client.post(f"/api/runs/{run['id']}/cancel", headers=same).json()["status"] == "cancelled"
    assert live.client.delete(f"/api/runs/{run['id']}").status_code == 204


def test_cors_origins_may_change_state(make_settings: Callable[..., Settings]) -> None:
    dev = "http://localhost:5173"
    with ThreadServer(make_settings(dispatcher=False, cors_origins=[dev])) as lv:
        assert lv.client.post("/api/runs", json={"name": "a"}, headers={"Origin": dev}).status_code == 201
        assert lv.client.post("/api/runs", json={"name": "b"}, headers={"Origin": EVIL}).status_code == 403


def test_viewer_websocket_refuses_a_foreign_origin(make_settings: Callable[..., Settings]) -> None:
    settings = make_settings(dispatcher=False, viewer=True, viser_port=free_port())
    with ThreadServer(settings) as lv:
        ws_url = f"ws://127.0.0.1:{settings.port}/viewer"

        async def attempt(origin: str) -> str:
            try:
                async with connect(ws_url, origin=origin, open_timeout=10):  # type: ignore[arg-type]
                    return "open"
            except websockets.exceptions.InvalidStatus as e:
                return str(e.response.status_code)

        assert asyncio.run(attempt(EVIL)) == "403"
        assert asyncio.run(attempt(lv.url)) == "open"


def _asgi_client(app: object, client_host: str) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=app, client=(client_host, 40000))  # type: ignore[arg-type]
    return httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1:8000")


def test_without_a_token_only_loopback_clients_are_answered(make_settings: Callable[..., Settings]) -> None:
    """However the server was started (uvicorn --factory --host 0.0.0.0 skips Settings.host), a
    client from another machine gets 403 unless a token is set. The app is called over ASGI with that
    client's address, as uvicorn calls it."""

    async def status(app: object, host: str, **kw: object) -> int:
        async with _asgi_client(app, host) as c:
            return (await c.get("/api/health", **kw)).status_code  # type: ignore[arg-type]

    app = create_app(make_settings(dispatcher=False))
    try:
        assert asyncio.run(status(app, "192.0.2.7")) == 403
        assert asyncio.run(status(app, "10.0.0.3")) == 403
        assert asyncio.run(status(app, "127.0.0.1")) == 200
        assert asyncio.run(status(app, "::1")) == 200
    finally:
        app.state.db_lock.release()
    token = "t0ken-" + "x" * 20
    app = create_app(make_settings(dispatcher=False, token=token))
    try:
        assert asyncio.run(status(app, "192.0.2.7")) == 200  # health needs no token
    finally:
        app.state.db_lock.release()


def test_security_headers(make_settings: Callable[..., Settings], tmp_path: Path) -> None:
    dist = tmp_path / "dist"
    dist.mkdir()
    inline = "window.__x = 1;"
    (dist / "index.html").write_text(f"<html><script>{inline}</script><script src='/a.js'></script></html>")
    with ThreadServer(make_settings(dispatcher=False, web_dist=dist)) as lv:
        page = lv.client.get("/")
        csp = page.headers["content-security-policy"]
        digest = base64.b64encode(hashlib.sha256(inline.encode()).digest()).decode()
        assert f"'sha256-{digest}'" in csp and "frame-ancestors 'self'" in csp and "object-src 'none'" in csp
        assert "default-src 'self'" in csp and "'unsafe-eval'" not in csp
        assert page.headers["x-content-type-options"] == "nosniff"
        assert page.headers["x-frame-options"] == "SAMEORIGIN"
        api = lv.client.get("/api/runs")
        assert api.headers["x-content-type-options"] == "nosniff"
        assert api.headers["content-security-policy"] == "frame-ancestors 'self'"
        docs = lv.client.get("/api/docs")  # Swagger UI loads from a CDN: not under the page policy
        assert docs.status_code == 200 and docs.headers["content-security-policy"] == "frame-ancestors 'self'"


def test_short_tokens_are_refused(make_settings: Callable[..., Settings], tmp_path: Path) -> None:
    for short in ["x", "s3cret", "f" * 15]:
        with pytest.raises(ValidationError, match="at least 16"):
            make_settings(token=short)
    assert make_settings(token="f" * 16).token == "f" * 16


def test_april_serve_refuses_a_short_token_in_one_line(tmp_path: Path) -> None:
    env = {"APRIL_TOKEN": "abc", "APRIL_DATABASE_URL": f"sqlite:///{tmp_path / 'e.db'}", "PATH": "/usr/bin"}
    out = subprocess.run([sys.executable, "-m", "server"], cwd=REPO_ROOT, env=env, capture_output=True,
                         text=True, timeout=60)  # fmt: skip
    assert out.returncode == 1 and "Traceback" not in out.stderr, out.stderr
    assert "error: APRIL_TOKEN" in out.stderr and "at least 16" in out.stderr, out.stderr


def test_token_is_never_written_to_the_log(make_settings: Callable[..., Settings], tmp_path: Path) -> None:
    """A real `python -m server` with a token: however a client sends it — `?token=`, its name
    percent-encoded (`?%74oken=`, `?tok%65n=`, `?TOKEN=`), its value percent-encoded, the
    Authorization header, even inside a path — no line of the server's log holds it; a query token
    opens only an event stream or a page, not an API call."""
    token = "very-secret-token-" + "9" * 10
    encoded = "".join(f"%{b:02X}" for b in token.encode())
    server = ServerProcess(make_settings(token=token, dispatcher=False), tmp_path / "server.log")
    client = server.start()
    try:
        with httpx.Client(base_url=client.base_url, timeout=10) as anon:
            for name in ("token", "%74oken", "tok%65n", "TOKEN"):
                # an API call: the query token is not a credential there (and is still redacted)
                assert anon.get(f"/api/runs?{name}={token}&limit=5").status_code == 401, name
                # an event stream, the one place EventSource can carry it
                with anon.stream("GET", f"/api/events?{name}={token}") as r:
                    assert r.status_code == 200 if name != "TOKEN" else 401, name
                anon.cookies.clear()  # the cookie a query token sets would open the next call
            with anon.stream("GET", f"/api/events?token={encoded}") as r:
                assert r.status_code == 200
            anon.cookies.clear()
            assert anon.get("/api/runs", params={"token": "wrong-" + token}).status_code == 401
            assert anon.get(f"/api/health?x=1&token={token}").status_code == 200
            headers = {"Authorization": f"Bearer {token}"}
            assert anon.get("/api/runs", headers=headers).status_code == 200
            assert anon.get(f"/api/runs/{token}", headers=headers).status_code == 422  # logged path
            assert anon.get(f"/api/nothing/{encoded}", headers=headers).status_code == 404
    finally:
        client.close()
        server.stop()
    log = server.log_path.read_text()
    assert "GET /api/events?%74oken=[redacted] HTTP" in log, log[-3000:]
    assert "GET /api/runs?tok%65n=[redacted]&limit=5" in log, log[-3000:]
    leaked = [line for line in log.splitlines() if token in line or encoded in line or token[5:20] in line]
    assert not leaked, leaked


def test_uvicorn_factory_gets_the_same_guard(make_settings: Callable[..., Settings], tmp_path: Path) -> None:
    settings = make_settings(dispatcher=False)
    argv = [sys.executable, "-m", "uvicorn", "--factory", "server.main:app_factory", "--host", "127.0.0.1",
            "--port", str(settings.port)]  # fmt: skip
    server = ServerProcess(settings, tmp_path / "factory.log", argv=argv)
    client = server.start()
    try:
        assert client.get("/api/health").status_code == 200
        assert client.get("/api/health", headers={"Host": "evil.example"}).status_code == 400
        assert client.post("/api/runs", json={}, headers={"Origin": EVIL}).status_code == 403
        # A second server on the same database, by any door, is refused with one clear line.
        second = ServerProcess(make_settings(dispatcher=False), tmp_path / "second.log", argv=argv[:-1] +
                               [str(free_port())])  # fmt: skip
        proc = second.spawn()
        assert proc.wait(timeout=60) != 0
        text = second.log_path.read_text()
        assert "is already served by pid" in text and "one server per database file" in text, text
        assert "Traceback" not in text, text
        time.sleep(0.1)
        assert client.get("/api/health").status_code == 200  # the first one is untouched
    finally:
        client.close()
        server.stop()


def test_a_workers_run_log_holds_no_token(tmp_path: Path) -> None:
    """What a worker writes into run.log (served by `GET /api/runs/{id}/log`) passes the same
    redaction: its run token and the user token, in a message, an argument of any type, a traceback,
    percent-encoded or not (a real process, the worker's own log set-up)."""
    run_token, user_token = "7.2." + "s" * 40, "user-token-" + "u" * 20
    log_path = tmp_path / "run.log"
    code = f"""
import logging, os
from pathlib import Path
os.environ["APRIL_TOKEN"] = {user_token!r}
from server.auth import install_log_redaction
from server.jobs.worker import _logs_to
install_log_redaction([{run_token!r}, os.environ["APRIL_TOKEN"]])
log = logging.getLogger("server.jobs.worker")
with _logs_to(Path({str(log_path)!r})):
    log.info("posting to %s", "http://h/api/ingest/runs/7/batch?token={run_token}")
    log.warning("refused: %s", RuntimeError("Bearer {run_token}"))
    log.info("asked %s", "/api/x?%74oken={user_token}")
    try:
        raise ValueError("{"".join(f"%{b:02x}" for b in user_token.encode())}")
    except ValueError:
        log.exception("failed")
"""
    subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, check=True, timeout=60)
    text = log_path.read_text()
    assert text.count("[redacted]") >= 4 and "Traceback" in text, text
    assert run_token not in text and user_token not in text and "s" * 30 not in text, text
