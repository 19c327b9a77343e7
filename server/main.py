"""The FastAPI app: wiring only. ``create_app(settings)`` for tests, ``serve(host, port)`` for ``april serve``.

Lifespan: open the database (schema made or migrated once, before any worker), start the SSE event
hub, the job dispatcher and, when ``server.viewer`` is installed, the viser viewer; stop them in
reverse order. The web UI is served at ``/`` when ``web/dist`` has been built.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

import anyio
import uvicorn
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse

from server import viewer_proxy
from server.api.main import api_router
from server.auth import TokenMiddleware
from server.db import init_db, make_engine
from server.events import EventHub
from server.settings import Settings
from server.web import mount_web

log = logging.getLogger(__name__)


def _start_viewer(app: FastAPI, settings: Settings) -> None:
    app.state.viewer = None
    if not settings.viewer:
        app.state.viewer_reason = "disabled (APRIL_VIEWER=false)"
        return
    if (
        importlib.util.find_spec("server.viewer") is None
        or importlib.util.find_spec("server.viewer.app") is None
    ):
        app.state.viewer_reason = "server.viewer is not installed"
        return
    try:
        app.state.viewer = importlib.import_module("server.viewer.app").start_viewer(settings)
    except Exception as e:  # the API keeps serving without a viewer
        log.exception("viewer failed to start")
        app.state.viewer_reason = f"failed to start: {e}"


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    settings: Settings = app.state.settings
    engine = app.state.engine
    await anyio.to_thread.run_sync(init_db, engine)
    app.state.hub = EventHub(engine)
    await app.state.hub.start()
    app.state.dispatcher = None
    if settings.dispatcher:
        from server.jobs.dispatcher import Dispatcher
        from server.jobs.executor import make_executor

        app.state.dispatcher = Dispatcher(
            settings, engine, make_executor(settings.executor, ray_address=settings.ray_address)
        )
        app.state.dispatcher.start()
    await anyio.to_thread.run_sync(_start_viewer, app, settings)
    try:
        yield
    finally:
        if app.state.viewer is not None:
            await anyio.to_thread.run_sync(app.state.viewer.stop)
        if app.state.dispatcher is not None:
            await anyio.to_thread.run_sync(app.state.dispatcher.stop)
        await app.state.hub.stop()
        engine.dispose()


async def _validation_error(_request: Request, exc: Exception) -> JSONResponse:
    """422 with FastAPI's usual ``detail`` plus ``field`` (dotted) and ``reason`` on every error."""
    assert isinstance(exc, RequestValidationError)
    detail: list[dict[str, Any]] = []
    for e in exc.errors():
        loc = [str(p) for p in e.get("loc", ()) if p not in ("body", "query", "path", "header")]
        reason = str(e.get("msg", "")).removeprefix("Value error, ")
        item = {k: v for k, v in e.items() if k in ("type", "loc", "msg")}
        detail.append({**item, "field": ".".join(loc) or "body", "reason": reason})
    return JSONResponse(status_code=422, content={"detail": detail})


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for these settings (read from ``APRIL_*`` when not given)."""
    settings = settings or Settings()
    settings.check()
    app = FastAPI(
        title="APRiL Lab",
        summary="Queue, run, watch and compare Auto-Perceptive RL experiments.",
        version="0.1.0",
        openapi_url="/api/openapi.json",
        docs_url="/api/docs",
        redoc_url=None,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.engine = make_engine(settings.database_url)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.include_router(api_router)
    app.include_router(viewer_proxy.router)  # before the web UI's catch-all mount at /
    if settings.token:
        app.add_middleware(TokenMiddleware, token=settings.token)
    # CORS outermost (added last), so preflights are answered before the token check.
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"], allow_credentials=True)  # fmt: skip
    app.state.web = mount_web(app, settings.web_dist)
    return app


class AprilServer(uvicorn.Server):
    """uvicorn that logs the dashboard's URLs once bound and ends SSE streams when shutting down
    (uvicorn waits for open connections to close, and an event stream never closes by itself)."""

    async def startup(self, sockets: Any = None) -> None:
        await super().startup(sockets)
        app: FastAPI = self.config.app  # type: ignore[assignment]
        settings: Settings = app.state.settings
        bound = [sock.getsockname()[1] for s in self.servers for sock in s.sockets]
        base = f"http://{settings.host}:{bound[0] if bound else settings.port}"
        log.info("APRiL Lab dashboard: %s/", base)
        log.info("API docs:            %s/api/docs", base)
        log.info("database:            %s", settings.database_url)
        viewer = getattr(app.state, "viewer", None)
        log.info("3-D viewer:          %s", f"{base}/viewer/ (proxied; viser on 127.0.0.1:{viewer.port})" if viewer else
                 f"unavailable ({getattr(app.state, 'viewer_reason', 'not started')})")  # fmt: skip
        if not app.state.web:
            log.info("web UI not built (no %s/index.html): run `make web`", settings.web_dist)

    async def shutdown(self, sockets: Any = None) -> None:
        hub = getattr(self.config.app.state, "hub", None)  # type: ignore[attr-defined]
        if hub is not None:
            hub.close_streams()
        await super().shutdown(sockets)


def serve(host: str | None = None, port: int | None = None, **overrides: Any) -> None:
    """``april serve``: uvicorn with the API, the dispatcher and the viewer; logs the URLs."""
    settings = Settings(
        **{k: v for k, v in {"host": host, "port": port, **overrides}.items() if v is not None}
    )
    settings.check()
    if not logging.getLogger().handlers:  # `python -m server`: no CLI set logging up
        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("server").setLevel(logging.INFO)
    app = create_app(settings)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info", lifespan="on")
    AprilServer(config).run()


app_factory = create_app  # `uvicorn --factory server.main:app_factory`
