"""The built web UI (``web/dist``) served at ``/``, with ``index.html`` for client-side routes."""

from __future__ import annotations

import base64
import hashlib
import re
from pathlib import Path

from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.responses import Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope


class SPAStaticFiles(StaticFiles):
    """Static files whose 404s (outside ``/api``) fall back to ``index.html``."""

    async def get_response(self, path: str, scope: Scope) -> Response:
        try:
            return await super().get_response(path, scope)
        except StarletteHTTPException as e:
            if e.status_code != 404 or path.startswith("api"):
                raise
            return await super().get_response("index.html", scope)


def mount_web(app: object, dist: Path) -> bool:
    """Mount ``dist`` at ``/`` when it holds an ``index.html``; return whether it did."""
    if not (Path(dist) / "index.html").is_file():
        return False
    app.mount("/", SPAStaticFiles(directory=dist, html=True), name="web")  # type: ignore[attr-defined]  # starlette's StaticFiles subclass, typed loosely
    return True


_INLINE_SCRIPT = re.compile(r"<script(?![^>]*\bsrc=)[^>]*>(.*?)</script>", re.DOTALL | re.IGNORECASE)


def page_csp(dist: Path) -> str | None:
    """The Content-Security-Policy of the web UI's pages: its own scripts (and the inline ones of
    ``index.html`` by hash), styles, images, SSE and fetches from this origin only; framed only by
    itself; None when the UI is not built."""
    index = Path(dist) / "index.html"
    if not index.is_file():
        return None
    hashes = [
        "'sha256-" + base64.b64encode(hashlib.sha256(m.group(1).encode()).digest()).decode() + "'"
        for m in _INLINE_SCRIPT.finditer(index.read_text(encoding="utf-8", errors="replace"))
    ]
    return "; ".join([
        "default-src 'self'", " ".join(["script-src 'self'", *hashes]), "style-src 'self' 'unsafe-inline'",
        "img-src 'self' data: blob:", "connect-src 'self'", "frame-src 'self'", "worker-src 'self' blob:",
        "frame-ancestors 'self'", "base-uri 'self'", "form-action 'self'", "object-src 'none'",
    ])  # fmt: skip
