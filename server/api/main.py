"""The ``/api`` router: every resource router under one prefix."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from server.api.routes import (
    artifacts,
    catalogue,
    claim,
    compare,
    episodes,
    events,
    groups,
    ingest,
    meta,
    metrics,
    runs,
    sensitivity,
    sweeps,
)
from server.api.routes import viewer as viewer_routes
from server.models import Message

# Answers any route may give besides its own (the guard's, the token's, a missing run's, a conflict).
ERRORS: dict[int | str, dict[str, Any]] = {
    code: {"model": Message, "description": why,  # JSON also where the route answers text or files
           "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Message"}}}}
    for code, why in {
        400: "Bad request (a Host or header refused)", 401: "API token (or a worker's run token) missing or wrong",
        403: "Refused (foreign origin or client, or a path outside the artifacts folder)",
        404: "Not found", 409: "Conflict with the run's state", 410: "Recorded but gone",
        413: "Request body too large", 503: "Service unavailable",
    }.items()
}  # fmt: skip

api_router = APIRouter(prefix="/api", responses=ERRORS)
for module in (meta, runs, metrics, episodes, artifacts, sweeps, compare, groups, events, ingest):
    api_router.include_router(module.router)
api_router.include_router(catalogue.router)  # GET /api/metrics/catalogue
api_router.include_router(viewer_routes.router)  # POST /api/viewer/show (server/api/routes/viewer.py)
api_router.include_router(sensitivity.router)  # GET /api/sweeps/{group}/sensitivity
api_router.include_router(claim.router)  # GET /api/compare/claim (server/api/routes/claim.py)
