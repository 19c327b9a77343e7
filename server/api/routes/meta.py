"""Health, the RunConfig schema, the presets (paper rows and recipes), a run's time estimate and the
viewer's address."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from pydantic import BaseModel

from april.config import RunConfig
from server.api.deps import SessionDep
from server.estimate import Estimate, estimate
from server.presets import Preset, RecipeName, RunRequest, presets, recipe_presets
from server.store import crud
from server.store.db import SCHEMA_VERSION

router = APIRouter(tags=["meta"])


class Health(BaseModel):
    """The server is up and the database answers."""

    status: str
    schema_version: int
    executor: str
    dispatcher: bool


class ViewerInfo(BaseModel):
    """Where the 3-D viewer is (``available`` false with the reason when it is not running).

    ``url`` is the viewer through the dashboard's own port (``/viewer``, same origin and token as
    the page; see server/viewer_proxy.py): embed ``{url}/?run=<id>&episode=<id>``. ``port`` and
    ``direct_url`` are viser's own loopback address, reachable only from this machine."""

    available: bool
    port: int | None = None
    url: str | None = None
    direct_url: str | None = None
    reason: str | None = None


@router.get("/health")
def health(session: SessionDep, request: Request) -> Health:
    """Liveness and the database's schema version (no token needed)."""
    crud.ping(session)
    s = request.app.state.settings
    return Health(status="ok", schema_version=SCHEMA_VERSION, executor=s.executor,
                  dispatcher=getattr(request.app.state, "dispatcher", None) is not None)  # fmt: skip


@router.get("/config/schema")
def config_schema() -> dict[str, Any]:
    """The RunConfig JSON schema with every default and description (for the launch form)."""
    return RunConfig.model_json_schema()


@router.get("/config/defaults")
def config_defaults() -> RunConfig:
    """The default RunConfig."""
    return RunConfig()


@router.get("/presets")
def list_presets() -> list[Preset]:
    """The named recipes (``kind`` ``recipe``: default, v1, fast, quick, goal, laid under the defaults), then one
    RunConfig per row of the paper's Tables 2 and 3 (``kind`` ``table_row``, with the paper's number)."""
    return recipe_presets() + presets()


@router.post("/estimate")
def estimate_run(body: RunRequest, session: SessionDep) -> Estimate:
    """How long this config (the body of ``POST /api/runs``) will take: the median wall time and
    phase seconds of the newest earlier finished runs of the same kind, with the basis."""
    return estimate(session, body.resolve())


@router.get("/estimate")
def estimate_preset(session: SessionDep, preset: RecipeName = "default") -> Estimate:  # type: ignore[valid-type]  # RecipeName: a Literal built at import
    """The estimate of a named recipe as it stands (``?preset=quick``)."""
    return estimate(session, RunRequest(preset=preset).resolve())


@router.get("/viewer")
def viewer(request: Request) -> ViewerInfo:
    """The viewer's URL through this server (and viser's loopback port), or why it is not running."""
    handle = getattr(request.app.state, "viewer", None)
    if handle is None:
        return ViewerInfo(available=False, reason=getattr(request.app.state, "viewer_reason", "not started"))
    base = str(request.base_url).rstrip("/")  # the host and port the caller reached us on
    return ViewerInfo(available=True, port=handle.port, url=f"{base}/viewer",
                      direct_url=f"http://127.0.0.1:{handle.port}")  # fmt: skip
