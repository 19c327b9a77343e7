"""Token check: when a token is configured, every route but ``/api/health`` needs it (else 401).

``/api/ingest/…`` (workers reporting a run) takes the run's own token instead, checked by its routes.

The token may come as ``Authorization: Bearer <token>``, an ``X-April-Token`` header, a ``token``
query parameter (for ``EventSource``, which cannot set headers) or the ``april_token`` cookie, which
a page load with ``?token=`` sets so the page's own requests carry it. A pure ASGI middleware, so
SSE streams pass through untouched.
"""

from __future__ import annotations

import hmac
import json
import logging
import re
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

from starlette.types import ASGIApp, Message, Receive, Scope, Send

OPEN_PATHS = frozenset({"/api/health"})
# The ingestion API checks its own credential, the per-run token (server/api/routes/ingest.py): a
# worker never holds the user token.
RUN_TOKEN_PREFIX = "/api/ingest/"
COOKIE = "april_token"


class TokenMiddleware:
    """Refuses requests without the configured token with 401."""

    def __init__(self, app: ASGIApp, token: str) -> None:
        self.app, self.token = app, token

    def _given(self, scope: Scope) -> tuple[str | None, bool]:
        headers = {k.decode("latin-1").lower(): v.decode("latin-1") for k, v in scope.get("headers", [])}
        auth = headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            return auth[7:].strip(), False
        if "x-april-token" in headers:
            return headers["x-april-token"], False
        query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
        if "token" in query:
            return query["token"][0], True
        cookie = SimpleCookie(headers.get("cookie", ""))
        if COOKIE in cookie:
            return cookie[COOKIE].value, False
        return None, False

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope.get("path", "")
        if (
            scope["type"] not in ("http", "websocket")
            or path in OPEN_PATHS
            or (scope["type"] == "http" and path.startswith(RUN_TOKEN_PREFIX))
        ):
            await self.app(scope, receive, send)
            return
        given, from_query = self._given(scope)
        if given is None or not hmac.compare_digest(given.encode(), self.token.encode()):
            if scope["type"] == "websocket":
                await send({"type": "websocket.close", "code": 4401})
                return
            why = "missing" if given is None else "wrong"
            body = json.dumps(
                {
                    "detail": f"API token {why}: send 'Authorization: Bearer <APRIL_TOKEN>' or ?token=<APRIL_TOKEN>"
                }
            ).encode()
            await send({"type": "http.response.start", "status": 401, "headers": [
                (b"content-type", b"application/json"), (b"www-authenticate", b"Bearer"),
                (b"content-length", str(len(body)).encode())]})  # fmt: skip
            await send({"type": "http.response.body", "body": body})
            return
        if not from_query:
            await self.app(scope, receive, send)
            return

        async def send_with_cookie(message: Message) -> None:
            if message["type"] == "http.response.start":
                cookie = f"{COOKIE}={self.token}; Path=/; HttpOnly; SameSite=Strict".encode()
                message = {**message, "headers": [*message.get("headers", []), (b"set-cookie", cookie)]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)


_TOKEN_IN_QUERY = re.compile(r"([?&]token=)[^&\s\"]*", re.IGNORECASE)


def redact(text: str) -> str:
    """``/api/events?token=abc&x=1`` → ``/api/events?token=[redacted]&x=1``."""
    return _TOKEN_IN_QUERY.sub(r"\1[redacted]", text)


class RedactTokenFilter(logging.Filter):
    """Takes ``?token=`` values out of log records (uvicorn's access log writes the full path)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple) and record.args:
            record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
        elif isinstance(record.msg, str) and "token=" in record.msg.lower():
            record.msg = redact(record.msg)
        return True


def install_log_redaction() -> None:
    """Put :class:`RedactTokenFilter` on uvicorn's access and error loggers (once)."""
    for name in ("uvicorn.access", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactTokenFilter) for f in logger.filters):
            logger.addFilter(RedactTokenFilter())
