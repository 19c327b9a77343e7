"""The metric catalogue: every metric key with its label, unit and direction (april.metrics.CATALOGUE).

The page reads labels and units from here instead of re-typing the keys (issue 25)."""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter

from april.metrics import CATALOGUE
from server.models import MetricCatalogue, MetricInfoPublic

router = APIRouter(prefix="/metrics", tags=["metrics"])

_CATALOGUE = MetricCatalogue(metrics=[MetricInfoPublic(**asdict(m)) for m in CATALOGUE])


@router.get("/catalogue")
def read_catalogue() -> MetricCatalogue:
    """Every metric key the core reports: label, unit shown (value × scale), lower or higher better."""
    return _CATALOGUE
