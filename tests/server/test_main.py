"""``april serve`` end to end (a real process: URLs logged, clean stop), and the viewer in the lifespan."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import httpx

from server.settings import REPO_ROOT, Settings
from tests.support.server import ThreadServer, free_port


def test_april_serve_logs_urls_and_stops_cleanly(tmp_path: Path) -> None:
    port = free_port()
    env = {**os.environ, "APRIL_DATABASE_URL": f"sqlite:///{tmp_path / 'e.db'}",
           "APRIL_ARTIFACTS_DIR": str(tmp_path / "artifacts"), "APRIL_VIEWER": "false",
           "APRIL_WEB_DIST": str(tmp_path / "no-web")}  # fmt: skip
    april = Path(sys.executable).with_name("april")
    proc = subprocess.Popen([str(april), "serve", "--port", str(port)], cwd=REPO_ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.2)
        assert httpx.get(f"http://127.0.0.1:{port}/api/health").json()["dispatcher"] is True
        ended = threading.Event()

        def listen() -> None:  # an open event stream must not keep the server from stopping
            try:
                with httpx.stream("GET", f"http://127.0.0.1:{port}/api/events", timeout=None) as r:
                    for _ in r.iter_lines():
                        pass
            except httpx.HTTPError:
                pass
            ended.set()

        threading.Thread(target=listen, daemon=True).start()
        time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    assert ended.wait(5), "the SSE stream was not ended by the shutdown"
    # uvicorn shuts down gracefully, then re-raises the signal it caught (exit status -15).
    assert proc.returncode in (0, -signal.SIGTERM) and "Application shutdown complete." in out, out
    assert f"APRiL Lab dashboard: http://127.0.0.1:{port}/" in out
    assert f"http://127.0.0.1:{port}/api/docs" in out and "3-D viewer:          unavailable" in out
    assert (tmp_path / "e.db").exists()  # made at first start


def test_viewer_started_by_the_lifespan_and_reported(make_settings: Callable[..., Settings]) -> None:
    settings = make_settings(dispatcher=False, viewer=True, viser_port=free_port())
    with ThreadServer(settings) as lv:
        info = lv.client.get("/api/viewer").json()
        assert info["available"] is True and isinstance(info["port"], int), info
        assert info["url"] == f"{lv.url}/viewer" and info["direct_url"] == f"http://127.0.0.1:{info['port']}"
        assert lv.client.get(f"{info['url']}/").status_code == 200  # viser serves its page, proxied
        assert httpx.get(info["direct_url"], timeout=10).status_code == 403  # its own port: the proxy's only
        port = info["port"]
    try:  # stopped with the server
        httpx.get(f"http://127.0.0.1:{port}", timeout=2)
        raise AssertionError("viewer still serving after the server stopped")
    except httpx.TransportError:
        pass
