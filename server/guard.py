"""The outermost middleware: who may talk to this server at all, and how much they may send.

Every HTTP request and websocket passes these checks before routing (and before the token check):

- **Loopback clients only without a token.** With no ``APRIL_TOKEN`` a request from a client that is
  not on loopback is refused (403), whatever started the server (``april serve``, ``python -m
  server``, ``uvicorn --factory server.main:app_factory --host 0.0.0.0``): the socket's peer decides,
  not a setting that one start path may skip.
- **Host allow-list** (DNS rebinding): the ``Host`` header must be a loopback name, or one of
  ``APRIL_ALLOWED_HOSTS``; a server bound elsewhere (token required) answers any host unless the
  list is set. Else 400.
- **Origin check** on state-changing methods (POST, PUT, PATCH, DELETE) and on websockets: a request
  a browser sends from another site carries that site's ``Origin``; it must be this server's own
  origin or one of ``APRIL_CORS_ORIGINS``. No ``Origin`` (curl, scripts) passes; ``Origin: null``
  does not. Else 403 (a websocket is closed before it is accepted: HTTP 403).
- **Body limit**: a body over ``APRIL_MAX_BODY_BYTES`` (1 MiB; a worker's file upload:
  ``APRIL_MAX_UPLOAD_BYTES``) is refused with 413, by its
  ``Content-Length`` or, for a chunked body, as soon as the bytes read pass the limit.
- **Headers** on every response: ``X-Content-Type-Options: nosniff``, ``X-Frame-Options:
  SAMEORIGIN`` and a ``Content-Security-Policy`` (the web UI's full policy on its pages,
  ``frame-ancestors 'self'`` elsewhere).
"""

from __future__ import annotations

import ipaddress
import json
import re
from urllib.parse import urlsplit

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from server.settings import Settings

UNSAFE_METHODS = frozenset({"POST", "PUT", "PATCH", "DELETE"})
FRAME_ONLY_CSP = "frame-ancestors 'self'"
UPLOAD = re.compile(r"/api/ingest/runs/[0-9]+/files/.+")


def _is_loopback_client(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def split_host(value: str) -> str:
    """The name part of a ``Host`` header value (``[::1]:8000`` → ``[::1]``, ``a:80`` → ``a``)."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[: value.find("]") + 1] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


class GuardMiddleware:
    """Refuses foreign clients, hosts and origins and oversize bodies; adds the security headers."""

    def __init__(self, app: ASGIApp, settings: Settings, page_csp: str | None = None) -> None:
        self.app, self.settings, self.page_csp = app, settings, page_csp
        self.origins = {o.rstrip("/").lower() for o in settings.cors_origins}

    async def _refuse(self, scope: Scope, send: Send, status: int, detail: str) -> None:
        if scope["type"] == "websocket":
            await send({"type": "websocket.close", "code": 4000 + status, "reason": detail[:120]})
            return
        body = json.dumps({"detail": detail}).encode()
        await send({"type": "http.response.start", "status": status, "headers": [
            (b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
            (b"x-content-type-options", b"nosniff"), (b"connection", b"close")]})  # fmt: skip
        await send({"type": "http.response.body", "body": body})

    def _check(self, scope: Scope, headers: dict[str, str]) -> tuple[int, str] | None:
        client = scope.get("client")
        if not self.settings.token and client and not _is_loopback_client(str(client[0])):
            return 403, (
                f"client {client[0]} refused: this server has no APRIL_TOKEN, so it answers loopback "
                "clients only (set APRIL_TOKEN to serve other machines)"
            )
        host_header = headers.get("host", "")
        host = split_host(host_header)
        if not host or not self.settings.host_allowed(host):
            return 400, (
                f"Host {host_header[:100]!r} refused: this server answers loopback names only; add the name "
                "to APRIL_ALLOWED_HOSTS to serve it"
            )
        method = scope.get("method", "GET") if scope["type"] == "http" else "WEBSOCKET"
        origin = headers.get("origin")
        if origin is not None and (method in UNSAFE_METHODS or method == "WEBSOCKET"):
            origin = origin.strip().rstrip("/").lower()
            parts = urlsplit(origin)
            same = parts.scheme in ("http", "https") and parts.netloc == host_header.strip().lower()
            if not same and origin not in self.origins:
                return 403, (
                    f"Origin {origin[:100]!r} refused for {method}: a page of another site may not change "
                    "this server's state (add it to APRIL_CORS_ORIGINS to allow it)"
                )
        if scope["type"] == "http":
            length = headers.get("content-length")
            if length is not None:
                try:
                    too_big = int(length) > self._limit(scope)
                except ValueError:
                    return 400, f"Content-Length {length[:40]!r} is not a number"
                if too_big:
                    return 413, self._too_big(scope)
        return None

    def _limit(self, scope: Scope) -> int:
        """A worker's file upload (``PUT /api/ingest/runs/{id}/files/…``) may be a checkpoint:
        ``APRIL_MAX_UPLOAD_BYTES``; every other body ``APRIL_MAX_BODY_BYTES``."""
        if scope.get("method") == "PUT" and UPLOAD.fullmatch(scope.get("path", "")):
            return self.settings.max_upload_bytes
        return self.settings.max_body_bytes

    def _too_big(self, scope: Scope | None = None) -> str:
        if scope is not None and self._limit(scope) != self.settings.max_body_bytes:
            return f"upload over {self.settings.max_upload_bytes} bytes refused (APRIL_MAX_UPLOAD_BYTES)"
        return f"request body over {self.settings.max_body_bytes} bytes refused (APRIL_MAX_BODY_BYTES)"

    def _headers(self, scope: Scope, message: Message) -> Message:
        headers = list(message.get("headers", []))
        names = {k.lower() for k, _ in headers}
        path = scope.get("path", "")
        html = any(k.lower() == b"content-type" and v.startswith(b"text/html") for k, v in headers)
        page = html and self.page_csp and not path.startswith(("/api", "/viewer"))
        extra = [(b"x-content-type-options", b"nosniff"), (b"x-frame-options", b"SAMEORIGIN"),
                 (b"content-security-policy", (self.page_csp if page else FRAME_ONLY_CSP).encode())]  # fmt: skip
        headers += [(k, v) for k, v in extra if k not in names]
        return {**message, "headers": headers}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        refused = self._check(scope, headers)
        if refused is not None:
            await self._refuse(scope, send, *refused)
            return
        if scope["type"] == "websocket":
            await self.app(scope, receive, send)
            return
        state = {"read": 0, "started": False, "refused": False}
        limit = self._limit(scope)

        async def guarded_receive() -> Message:
            message = await receive()
            if message["type"] == "http.request" and not state["refused"]:
                state["read"] += len(message.get("body", b""))
                if state["read"] > limit:  # a chunked body past the limit: stop the app, then answer 413
                    state["refused"] = True
                    return {"type": "http.disconnect"}
            return message

        async def guarded_send(message: Message) -> None:
            if state["refused"]:
                return
            if message["type"] == "http.response.start":
                state["started"] = True
                message = self._headers(scope, message)
            await send(message)

        await self.app(scope, guarded_receive, guarded_send)
        if state["refused"] and not state["started"]:  # after the app cleaned up (a half-written upload)
            await self._refuse(scope, send, 413, self._too_big(scope))
