"""The dashboard as a child process (:class:`ServerProcess`) or in a thread of this process
(:class:`ThreadServer`), and a free loopback port: the one helper of each that the benchmarks and the
tests (through :mod:`tests.support.server`) use.

It lives here rather than in ``tests/support`` because the benchmarks ship in this package and need
it too (``benchmarks.viewer_demo.serve_dashboard`` is a :class:`ThreadServer`); the tests import it
from ``tests.support.server``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import httpx
import uvicorn
from fastapi import FastAPI

from server.main import AprilServer, create_app
from server.settings import REPO_ROOT, Settings


def free_port() -> int:
    """A TCP port free on loopback right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Live:
    """A running server: its base URL, settings, an HTTP client (with the token) and, for a
    :class:`ThreadServer`, the FastAPI app itself (``app.state.viewer`` and the like)."""

    url: str
    settings: Settings
    client: httpx.Client
    app: FastAPI | None = None

    def wait_status(self, run_id: int, statuses: set[str], timeout: float = 120.0) -> dict[str, Any]:
        """Poll a run until its status is one of ``statuses``; fail with its state otherwise."""
        deadline = time.monotonic() + timeout
        run: dict[str, Any] = {}
        while time.monotonic() < deadline:
            run = self.client.get(f"/api/runs/{run_id}").json()
            if run["status"] in statuses:
                return run
            time.sleep(0.2)
        raise AssertionError(f"run {run_id} never reached {statuses}: {json.dumps(run)[:2000]}")


class ThreadServer:
    """The dashboard app served by uvicorn in a background thread of this process (lifespan, and the
    dispatcher when ``settings.dispatcher``): ``with ThreadServer(settings) as live:`` starts it and
    waits until it listens (up to ``start_timeout_s``), and on exit stops it."""

    def __init__(self, settings: Settings, *, start_timeout_s: float = 60.0) -> None:
        self.settings = settings
        self.start_timeout_s = start_timeout_s
        self.app = create_app(settings)
        config = uvicorn.Config(self.app, host="127.0.0.1", port=settings.port, log_level="warning")
        self.server = AprilServer(config)
        self.thread = threading.Thread(target=self.server.run, name="dashboard", daemon=True)
        self.client: httpx.Client | None = None

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.settings.port}"

    def __enter__(self) -> Live:
        self.thread.start()
        deadline = time.monotonic() + self.start_timeout_s
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                self.server.should_exit = True
                raise RuntimeError(f"the dashboard did not start on {self.url} in {self.start_timeout_s:g} s")
            time.sleep(0.02)
        headers = {"Authorization": f"Bearer {self.settings.token}"} if self.settings.token else {}
        self.client = httpx.Client(base_url=self.url, timeout=30, headers=headers)
        return Live(self.url, self.settings, self.client, self.app)

    def __exit__(self, *exc: object) -> None:
        if self.client is not None:
            self.client.close()
        self.server.should_exit = True
        self.thread.join(timeout=60)


class ServerProcess:
    """``python -m server`` as a child process (its own session, so a test can SIGKILL it alone).

    Built from :class:`Settings` (database, artifacts, port, token, web UI, dispatcher) plus ``env``
    (extra ``APRIL_*`` variables, e.g. ``{"APRIL_CONCURRENCY": "2"}``); its output is appended to
    ``log_path``. A context manager: ``with ServerProcess.in_folder(tmp) as srv:`` starts it, waits
    for ``/api/health``, and stops it (SIGTERM, then SIGKILL) on exit.
    """

    def __init__(
        self,
        settings: Settings,
        log_path: Path,
        *,
        env: dict[str, str] | None = None,
        argv: list[str] | None = None,
    ) -> None:
        self.settings, self.log_path = settings, Path(log_path)
        self.extra_env = dict(env or {})
        self.argv = argv or [sys.executable, "-m", "server"]
        self.proc: subprocess.Popen[bytes] | None = None
        self.client: httpx.Client | None = None
        self._log: IO[bytes] | None = None

    @classmethod
    def in_folder(
        cls,
        folder: Path,
        env: dict[str, str] | None = None,
        *,
        db_name: str = "experiments.db",
        **settings: Any,
    ) -> ServerProcess:
        """A server over ``folder/<db_name>`` and ``folder/artifacts`` on a free port (viewer off)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        base: dict[str, Any] = {"database_url": f"sqlite:///{folder / db_name}", "artifacts_dir": folder / "artifacts",
                                "port": free_port(), "viewer": False, "web_dist": folder / "no-web"}  # fmt: skip
        return cls(Settings(**{**base, **settings}), folder / "server.log", env=env)

    # --- what it is -------------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self.settings.port

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.settings.port}"

    @property
    def db_url(self) -> str:
        return self.settings.database_url

    @property
    def artifacts(self) -> Path:
        return Path(self.settings.artifacts_dir)

    def headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.settings.token}"} if self.settings.token else {}

    def env(self) -> dict[str, str]:
        s = self.settings
        env = {**os.environ, "APRIL_DATABASE_URL": s.database_url, "APRIL_ARTIFACTS_DIR": str(s.artifacts_dir),
               "APRIL_PORT": str(s.port), "APRIL_HOST": s.host, "APRIL_VIEWER": "true" if s.viewer else "false",
               "APRIL_VISER_PORT": str(s.viser_port), "APRIL_POLL_S": str(s.poll_s),
               "APRIL_DISPATCHER": "true" if s.dispatcher else "false", "APRIL_CONCURRENCY": str(s.concurrency),
               "APRIL_CANCEL_GRACE_S": str(s.cancel_grace_s), "APRIL_WEB_DIST": str(s.web_dist)}  # fmt: skip
        env.pop("APRIL_TOKEN", None)
        if s.token:
            env["APRIL_TOKEN"] = s.token
        return {**env, **self.extra_env}

    # --- its life ---------------------------------------------------------------------------------
    def spawn(self) -> subprocess.Popen[bytes]:
        """Start the process (not waiting for it to answer)."""
        if self._log is None or self._log.closed:
            self._log = self.log_path.open("ab")
        self.proc = subprocess.Popen(self.argv, cwd=REPO_ROOT, env=self.env(), stdout=self._log,
                                     stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip
        return self.proc

    def log_tail(self, chars: int = 3000) -> str:
        return self.log_path.read_text(errors="replace")[-chars:] if self.log_path.exists() else ""

    def start(self, timeout_s: float = 60.0) -> httpx.Client:
        """Spawn, wait until ``/api/health`` answers 200; an HTTP client on it (also ``self.client``)."""
        proc = self.spawn()
        if self.client is not None:
            self.client.close()
        self.client = httpx.Client(base_url=self.url, timeout=30, headers=self.headers())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                raise RuntimeError(f"the server exited with {proc.returncode}; its log:\n{self.log_tail()}")
            try:
                if self.client.get("/api/health", timeout=2).status_code == 200:
                    return self.client
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.stop()
        raise RuntimeError(f"the server did not answer in {timeout_s:g} s; its log:\n{self.log_tail()}")

    def kill(self) -> None:
        """SIGKILL the server process (no shutdown hook runs; its workers notice and exit)."""
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def stop(self, timeout_s: float = 30.0) -> None:
        """SIGTERM (a graceful shutdown), SIGKILL after ``timeout_s``."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)

    def restart(self, away_s: float) -> float:
        """Stop, wait ``away_s``, start again on the same port and file; the outage in seconds."""
        t = time.perf_counter()
        self.stop()
        time.sleep(away_s)
        self.start()
        return time.perf_counter() - t

    def close(self) -> None:
        self.stop()
        if self.client is not None:
            self.client.close()
            self.client = None
        if self._log is not None:
            self._log.close()

    def __enter__(self) -> ServerProcess:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
