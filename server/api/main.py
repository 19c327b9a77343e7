"""The ``/api`` router: every resource router under one prefix."""

from __future__ import annotations

from fastapi import APIRouter

from server.api.routes import artifacts, compare, episodes, events, groups, meta, metrics, runs, sweeps

api_router = APIRouter(prefix="/api")
for module in (meta, runs, metrics, episodes, artifacts, sweeps, compare, groups, events):
    api_router.include_router(module.router)
