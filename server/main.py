"""The FastAPI app: wiring only. ``create_app(settings)`` for tests, ``serve(host, port)`` for ``april serve``.

Lifespan: open the database (schema made or migrated once, before any worker), start the SSE event
hub, the job dispatcher and, when ``server.viewer`` is installed, the viser viewer; stop them in
reverse order. The web UI is served at ``/`` when ``web/dist`` has been built.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import re
import sys
import threading
import weakref
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any, NoReturn

import anyio
import uvicorn
from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse, RedirectResponse, Response
from pydantic import ValidationError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.routing import Match, Mount

from server import viewer_proxy
from server.api.cache import BodyCache
from server.api.deps import HEAD_SCOPE_KEY
from server.api.main import api_router
from server.api.routes.ingest import credential_refusal
from server.auth import TokenMiddleware, install_log_redaction
from server.events import EventHub
from server.guard import GuardMiddleware
from server.jobs.dispatcher import Dispatcher
from server.jobs.executors import make_executor
from server.lock import LockHeld
from server.settings import Settings
from server.store.db import init_db, make_engine
from server.store.owner import acquire_owner_lock
from server.web import mount_web, page_csp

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
    # Sync routes run in anyio's thread pool (40 threads by default): past a few, threads only
    # contend for the GIL and the connection pool, so under many clients throughput fell and p95
    # rose; a small pool keeps the queue on the event loop instead (issue 23, results/load.json).
    anyio.to_thread.current_default_thread_limiter().total_tokens = settings.threads
    await anyio.to_thread.run_sync(init_db, engine)
    app.state.hub = EventHub(engine)
    await app.state.hub.start()
    app.state.dispatcher = None
    if settings.dispatcher:
        app.state.dispatcher = Dispatcher(
            settings,
            engine,
            make_executor(
                settings.executor, ray_address=settings.ray_address, worker_nice=settings.worker_nice
            ),
        )
        app.state.dispatcher.start()
    await anyio.to_thread.run_sync(_start_viewer, app, settings)
    # The comparison's bootstrap imports scipy.stats on first use (about 1 s of CPU): done here, beside
    # the first requests, rather than inside one of them while its clients wait.
    threading.Thread(
        target=importlib.import_module, args=("scipy.stats",), name="warm-imports", daemon=True
    ).start()
    try:
        yield
    finally:
        if app.state.viewer is not None:
            await anyio.to_thread.run_sync(app.state.viewer.stop)
        if app.state.dispatcher is not None:
            await anyio.to_thread.run_sync(app.state.dispatcher.stop)
        await app.state.hub.stop()
        engine.dispose()
        if app.state.db_lock is not None:
            app.state.db_lock.release()


MAX_ECHOED_ERRORS = 20  # a body of a million unknown keys gets 20 errors back, not a million
MAX_ECHOED_CHARS = 200  # of each key and message echoed


def _short(v: Any) -> Any:
    return v if not isinstance(v, str) or len(v) <= MAX_ECHOED_CHARS else v[:MAX_ECHOED_CHARS] + "…"


async def _validation_error(request: Request, exc: Exception) -> Response:
    """422 with FastAPI's usual ``detail`` plus ``field`` (dotted) and ``reason`` on every error;
    at most :data:`MAX_ECHOED_ERRORS` of them (a last item says how many more), keys and messages cut.
    A path parameter refused at a path documented for other methods (``DELETE /api/runs/cancel``:
    no run id, but ``POST`` answers there) is a 405 with that path's ``Allow``, not a 422."""
    assert isinstance(exc, RequestValidationError)
    errors = list(exc.errors())
    if request.url.path.startswith("/api/ingest/"):  # the run token is checked before the body
        refused = await anyio.to_thread.run_sync(credential_refusal, request)
        if refused is not None:
            return await _http_error(request, refused)
    documented = _documented_methods(request)
    if (
        documented
        and request.method not in documented
        and all(tuple(e.get("loc", ()))[:1] == ("path",) for e in errors)
    ):
        return _method_not_allowed(request)
    detail: list[dict[str, Any]] = []
    for e in errors[:MAX_ECHOED_ERRORS]:
        loc = [_short(p if isinstance(p, int) else str(p)) for p in e.get("loc", ())]
        field = [str(p) for p in loc if p not in ("body", "query", "path", "header")]
        reason = _short(str(e.get("msg", "")).removeprefix("Value error, "))
        detail.append({"type": str(e.get("type", "value_error")), "loc": loc, "msg": _short(str(e.get("msg", ""))),
                       "field": ".".join(field) or "body", "reason": reason})  # fmt: skip
    if len(errors) > MAX_ECHOED_ERRORS:
        more = f"{len(errors) - MAX_ECHOED_ERRORS} more errors not shown"
        detail.append({"type": "too_many_errors", "loc": [], "msg": more, "field": "body", "reason": more})
    return JSONResponse(status_code=422, content={"detail": detail})


async def _http_error(request: Request, exc: Exception) -> Response:
    """HTTPException as FastAPI answers it, except a 422 always carries the documented list shape
    (``detail: [{type, loc, msg, field, reason}]``), also when the route gave one message."""
    assert isinstance(exc, StarletteHTTPException)
    if exc.status_code == 405 or (exc.status_code == 404 and _api_path(request) and request.method not in
                                  (methods := allowed_methods(request)) and methods != ["OPTIONS"]):  # fmt: skip
        # (a 404 for an API path whose route exists under other methods: the web UI's mount at / took
        # the request, having no API route for this method)
        return _method_not_allowed(request)
    if exc.status_code != 422 or isinstance(exc.detail, list):
        return await http_exception_handler(request, exc)
    field = getattr(exc, "field", None) or "request"
    msg = str(exc.detail) if len(str(exc.detail)) <= 2000 else str(exc.detail)[:2000] + "…"
    item = {"type": "value_error", "loc": field.split("."), "msg": msg, "field": field, "reason": msg}
    return JSONResponse(status_code=422, content={"detail": [item]}, headers=exc.headers)


CANDIDATE_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


class _BodyNotWanted(OSError):
    """What a HEAD answer's app gets for sending more of a streamed body: as if the client had left
    (ASGI: ``send`` on a closed connection raises an OSError), so a file or an event stream stops."""


class HeadAsGet:
    """``HEAD`` is answered wherever ``GET`` is (RFC 9110 §9.3.2): the request is routed and answered
    as a GET, and the answer's status and headers (``Content-Length`` included) go out without its
    body. The answer is complete once its headers are sent; the app, whose body goes nowhere, reads
    a disconnect, and a streamed body (a file, an event stream) is stopped at its first chunk.
    FastAPI routes answer only the methods they name: without this every GET route answered 405."""

    def __init__(self, app: Any) -> None:
        self.app = app

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        if scope["type"] != "http" or scope["method"] != "HEAD":
            await self.app(scope, receive, send)
            return
        done = False

        async def receive_head() -> Any:
            return {"type": "http.disconnect"} if done else await receive()

        async def send_head(message: Any) -> None:
            nonlocal done
            if not done and message["type"] == "http.response.start":
                await send(message)
                done = True
                await send({"type": "http.response.body", "body": b"", "more_body": False})
            elif done and message["type"] == "http.response.body" and message.get("more_body", False):
                raise _BodyNotWanted("HEAD: the body is not sent")

        try:
            await self.app({**scope, "method": "GET", HEAD_SCOPE_KEY: True}, receive_head, send_head)
        except (OSError, ClientDisconnect):
            if not done:
                raise


def _api_path(request: Request) -> bool:
    return request.url.path == "/api" or request.url.path.startswith("/api/")


_HTTP_METHODS = frozenset(m.lower() for m in CANDIDATE_METHODS)


def _documented_methods(request: Request) -> set[str] | None:
    """The methods the OpenAPI schema documents at this request's path, reading a path parameter
    only where its value fits the parameter's type (``/api/runs/cancel`` is no ``/api/runs/{run_id}``,
    an integer); None when no documented path matches (the docs, the schema, the viewer, the UI)."""
    table = getattr(request.app.state, "allow_table", None)
    if table is None:
        table = []
        for template, item in request.app.openapi().get("paths", {}).items():
            types = {p["name"]: p.get("schema", {}).get("type") for op in item.values() if isinstance(op, dict)
                     for p in op.get("parameters", []) if p.get("in") == "path"}  # fmt: skip
            pattern = re.sub(r"\\\{(\w+)\\\}", r"(?P<\1>[^/]+)", re.escape(template))
            table.append((re.compile(pattern), types, {m.upper() for m in item if m in _HTTP_METHODS}))
        request.app.state.allow_table = table
    found: set[str] | None = None
    for pattern, types, methods in table:
        m = pattern.fullmatch(request.url.path)
        if m and all(
            types.get(k) != "integer" or re.fullmatch(r"-?\d+", v) for k, v in m.groupdict().items()
        ):
            found = (found or set()) | methods
    return found


def allowed_methods(request: Request) -> list[str]:
    """The methods answered at this request's path, ``OPTIONS`` included, sorted.

    A path the OpenAPI schema documents answers the methods documented there (its integer path
    parameters read only from digits). Elsewhere each candidate method is routed as the app would
    route it (the first route that fully matches);
    the web UI's file mount answers GET and HEAD, outside ``/api`` only. Starlette's own 405 names only the methods of
    the first route whose path matched (``POST`` for ``/api/runs``, which also lists runs with GET).
    """
    documented = _documented_methods(request)
    allowed = {"OPTIONS", *(documented or ())}
    for method in CANDIDATE_METHODS if documented is None else ():
        scope = {**request.scope, "method": method}
        for route in request.app.router.routes:
            match, _ = route.matches(scope)
            if match == Match.FULL:
                if not isinstance(route, Mount) or (method in ("GET", "HEAD") and not _api_path(request)):
                    allowed.add(method)
                break
    if "GET" in allowed:  # answered as a GET without its body (HeadAsGet)
        allowed.add("HEAD")
    return sorted(allowed)


def _method_not_allowed(request: Request) -> Response:
    """``OPTIONS``: 204 with ``Allow``. Any other method the path does not answer: 405 with the full
    ``Allow`` and a message that names the method, the path and the allowed methods."""
    methods = allowed_methods(request)
    if methods == ["OPTIONS"]:  # no route at this path (the web UI's mount sent it here): not found
        return JSONResponse(status_code=404, content={"detail": "Not Found"})
    allow = ", ".join(methods)
    if request.method == "OPTIONS":
        return Response(status_code=204, headers={"Allow": allow})
    method = "HEAD" if request.scope.get(HEAD_SCOPE_KEY) else request.method
    msg = f"{method} is not allowed on {request.url.path[:200]}; allowed: {allow}"
    return JSONResponse(status_code=405, content={"detail": msg}, headers={"Allow": allow})


async def _to_api(request: Request) -> Response:
    """``GET /openapi.json`` → 308 to ``/api/openapi.json`` (``/docs`` → ``/api/docs``), not the web page."""
    query = f"?{request.url.query}" if request.url.query else ""
    return RedirectResponse(f"/api{request.url.path}{query}", status_code=308)


def create_app(settings: Settings | None = None) -> FastAPI:
    """The app for these settings (read from ``APRIL_*`` when not given)."""
    settings = settings or Settings()
    settings.check()
    install_log_redaction([settings.token] if settings.token else [])
    # One server per database (a file lock, or PostgreSQL's advisory lock), taken before anything
    # opens it; held until the lifespan ends.
    db_lock = acquire_owner_lock(
        settings.database_url, settings.db_path, f"APRiL Lab server, port {settings.port}"
    )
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
    app.state.db_lock = db_lock
    if db_lock is not None:  # an app that is never served releases the lock when collected
        weakref.finalize(app, db_lock.release)
    app.state.engine = make_engine(settings.database_url)
    app.state.bodies = BodyCache()  # memoised read answers of this app's database (server/api/cache.py)
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_exception_handler(StarletteHTTPException, _http_error)
    app.include_router(api_router)
    app.include_router(viewer_proxy.router)  # before the web UI's catch-all mount at /
    for old_path in ("/openapi.json", "/docs"):  # FastAPI's usual places: the schema is under /api
        app.add_api_route(old_path, _to_api, methods=["GET"], include_in_schema=False)
    app.add_middleware(HeadAsGet)  # innermost of the middleware: the checks below see the HEAD
    if settings.token:
        app.add_middleware(TokenMiddleware, token=settings.token)
    # CORS outermost (added last), so preflights are answered before the token check.
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=settings.cors_origins, allow_methods=["*"],
                           allow_headers=["*"], allow_credentials=True)  # fmt: skip
    app.state.web = mount_web(app, settings.web_dist)
    # Outermost: foreign clients, hosts and origins and oversize bodies never reach a route.
    app.add_middleware(GuardMiddleware, settings=settings, page_csp=page_csp(settings.web_dist))
    return app


class AprilServer(uvicorn.Server):
    """uvicorn that logs the dashboard's URLs once bound and ends SSE streams when shutting down
    (uvicorn waits for open connections to close, and an event stream never closes by itself)."""

    async def startup(self, sockets: Any = None) -> None:
        await super().startup(sockets)
        app: FastAPI = self.config.app  # type: ignore[assignment]  # uvicorn types config.app as any ASGI app; ours is the FastAPI one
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
        hub = getattr(self.config.app.state, "hub", None)  # type: ignore[attr-defined]  # an ASGI app has no .state in uvicorn's types; ours is FastAPI
        if hub is not None:
            hub.close_streams()
        await super().shutdown(sockets)


def _refuse_to_start(e: Exception) -> NoReturn:
    """Settings that cannot be served: one ``error:`` line on stderr and exit status 1."""
    reason = str(e)
    if isinstance(e, ValidationError):
        reason = "; ".join(f"APRIL_{'_'.join(map(str, x['loc'])).upper()}: {x['msg']}" for x in e.errors())
    print(f"error: {reason.replace('Value error, ', '')}", file=sys.stderr, flush=True)  # noqa: T201
    raise SystemExit(1)


def serve(host: str | None = None, port: int | None = None, **overrides: Any) -> None:
    """``april serve``: uvicorn with the API, the dispatcher and the viewer; logs the URLs.

    Settings that cannot be served (a short token, a non-loopback host without one, a database
    another server owns) end the process with status 1 and one ``error:`` line, not a traceback."""
    if not logging.getLogger().handlers:  # `python -m server`: no CLI set logging up
        logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("server").setLevel(logging.INFO)
    try:
        settings = Settings(
            **{k: v for k, v in {"host": host, "port": port, **overrides}.items() if v is not None}
        )
        app = create_app(settings)
    except (ValidationError, LockHeld, ValueError) as e:
        _refuse_to_start(e)
    config = uvicorn.Config(app, host=settings.host, port=settings.port, log_level="info", lifespan="on")
    AprilServer(config).run()


def app_factory() -> FastAPI:
    """``uvicorn --factory server.main:app_factory``: :func:`create_app` from ``APRIL_*``, refusing
    what cannot be served in one line like ``april serve`` (the guard in the app answers loopback
    clients only when no token is set, whatever ``--host`` uvicorn binds)."""
    try:
        return create_app()
    except (ValidationError, LockHeld, ValueError) as e:
        _refuse_to_start(e)
