"""Token check: when a token is configured, every route but ``/api/health`` needs it (else 401).

``/api/ingest/…`` (workers reporting a run) takes the run's own token instead, checked by its routes.

The token may come as ``Authorization: Bearer <token>``, an ``X-April-Token`` header, the
``april_token`` cookie, or a ``token`` query parameter — the last only where a client cannot send a
header: an event stream (``EventSource``), a websocket, and a page load (not ``/api/…``), which sets
the cookie so the page's own requests carry it. A pure ASGI middleware, so SSE streams pass through
untouched.

Logs never hold a token: :func:`install_log_redaction` puts a log-record factory on the process
(every logger, every handler: uvicorn's access and error logs, a worker's ``run.log``) that takes
out of each record's message, arguments and traceback text every query parameter whose *decoded*
name is ``token`` (``?%74oken=``, ``?tok%65n=``, ``?TOKEN=``), and every occurrence of a registered
secret (the user token, a worker's run token), as given or percent-encoded.
"""

from __future__ import annotations

import hmac
import json
import logging
import re
from collections.abc import Callable, Iterable
from http.cookies import SimpleCookie
from urllib.parse import parse_qs, unquote_plus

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
        if query_token_allowed(scope):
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
                    "detail": f"API token {why}: send 'Authorization: Bearer <APRIL_TOKEN>' (or ?token=<APRIL_TOKEN> on a page or an event stream)"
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


def query_token_allowed(scope: Scope) -> bool:
    """Whether ``?token=`` may authenticate this request: a websocket, an event stream
    (``…/events``: ``EventSource`` sends no header) or a page load (any path outside ``/api/``, the
    proxied viewer's included); an API call sends a header or the cookie instead."""
    path = scope.get("path", "")
    return scope["type"] == "websocket" or not path.startswith("/api/") or path.endswith("/events")


REDACTED = "[redacted]"
_SECRETS: set[str] = set()  # the tokens this process knows (install_log_redaction)
# a query parameter anywhere in a text: its separator, its (still encoded) name and its value
_PARAM = re.compile(r"([?&;])([^=&;?\s\"'#]*)=([^&;\s\"'#]*)")
_ENCODED_WORD = re.compile(r"[^\s\"']*%[0-9A-Fa-f]{2}[^\s\"']*")
_TOKEN_NAMES = frozenset({"token", COOKIE})


def redact(text: str, secrets: Iterable[str] = ()) -> str:
    """``text`` without tokens: the value of every query parameter whose name, decoded, is
    ``token`` (``/api/events?%74oken=abc&x=1`` → ``/api/events?%74oken=[redacted]&x=1``), and every
    occurrence of a secret, as it is or inside a percent-encoded word."""
    secrets = [x for x in (*_SECRETS, *secrets) if x]

    def param(m: re.Match[str]) -> str:
        name, value = unquote_plus(m.group(2)).strip().lower(), unquote_plus(m.group(3))
        if name in _TOKEN_NAMES or any(x in value for x in secrets):
            return f"{m.group(1)}{m.group(2)}={REDACTED}"
        return m.group(0)

    if "=" in text:
        text = _PARAM.sub(param, text)
    for secret in secrets:
        text = text.replace(secret, REDACTED)
    if "%" in text and secrets:
        text = _ENCODED_WORD.sub(
            lambda m: REDACTED if any(x in unquote_plus(m.group(0)) for x in secrets) else m.group(0), text
        )
    return text


def _scrub(record: logging.LogRecord) -> None:
    """Redact a record in place: its message, its arguments (uvicorn's access formatter reads them
    one by one) and its traceback's text."""
    if isinstance(record.msg, str):
        record.msg = redact(record.msg)
    if isinstance(record.args, tuple) and record.args:
        record.args = tuple(redact(a) if isinstance(a, str) else a for a in record.args)
    elif isinstance(record.args, dict) and record.args:
        record.args = {k: redact(v) if isinstance(v, str) else v for k, v in record.args.items()}
    if _SECRETS and record.args:  # an argument of another type whose text holds a secret
        try:
            message = record.getMessage()
        except Exception:  # noqa: BLE001 - a malformed record is logging's to report
            return
        clean = redact(message)
        if clean != message:
            record.msg, record.args = clean, ()
    if record.exc_info and not record.exc_text:
        record.exc_text = redact(logging.Formatter().formatException(record.exc_info))


_RecordFactory = Callable[..., logging.LogRecord]
_OURS: list[_RecordFactory] = []  # the factories install_log_redaction made (so a second call adds none)


def _redacting_factory(base: _RecordFactory) -> _RecordFactory:
    def factory(*args: object, **kwargs: object) -> logging.LogRecord:
        record = base(*args, **kwargs)
        _scrub(record)
        return record

    _OURS.append(factory)
    return factory


def install_log_redaction(secrets: Iterable[str] = ()) -> None:
    """Redact tokens from every log record this process makes from now on (module doc); ``secrets``
    (the user token, a run token) are taken out wherever they appear. Idempotent."""
    _SECRETS.update(x for x in secrets if x)
    base = logging.getLogRecordFactory()
    if base not in _OURS:
        logging.setLogRecordFactory(_redacting_factory(base))
