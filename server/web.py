"""The built web UI (``web/dist``) served at ``/``, with ``index.html`` for client-side routes."""

from __future__ import annotations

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
    app.mount("/", SPAStaticFiles(directory=dist, html=True), name="web")  # type: ignore[attr-defined]
    return True
