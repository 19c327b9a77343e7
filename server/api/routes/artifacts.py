"""A run's artifacts (checkpoints, evaluation, frames) and its log."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query
from fastapi.responses import FileResponse, PlainTextResponse

from server.api.deps import RunDep, SessionDep, SettingsDep
from server.jobs.worker import log_tail
from server.models import ARTIFACT_NAME_MAX, ARTIFACT_NAME_PATTERN, ArtifactPublic
from server.store import crud

router = APIRouter(prefix="/runs/{run_id}", tags=["artifacts"])
_PLAIN = re.compile(
    ARTIFACT_NAME_PATTERN.removeprefix("^").removesuffix("$")
)  # fullmatch: no $-before-newline


def check_name(name: str) -> None:
    """Refuse artifact names outside the plain-name rule (:data:`server.models.ARTIFACT_NAME_PATTERN`:
    nothing that could leave the run's folder, no control character, no part a file system refuses)."""
    if len(name) > ARTIFACT_NAME_MAX or _PLAIN.fullmatch(name) is None:
        raise HTTPException(
            400,
            detail=f"artifact name {name!r} refused: use a plain name such as 'policy.pt' or "
            "'episodes/eval-0.npz' (ASCII letters, digits and ._+=,@- in '/'-separated parts)",
        )


@router.get("/artifacts")
def list_artifacts(run: RunDep, session: SessionDep) -> list[ArtifactPublic]:
    """A run's artifacts with size and sha256."""
    return [
        ArtifactPublic.model_validate(a, from_attributes=True)
        for a in crud.list_artifacts(session, run_id=run.id or 0)
    ]


@router.get("/artifacts/{name:path}", response_class=FileResponse)
def read_artifact(run: RunDep, name: str, session: SessionDep, settings: SettingsDep) -> FileResponse:
    """The bytes of one artifact."""
    check_name(name)
    art = crud.get_artifact(session, run_id=run.id or 0, name=name)
    if art is None:
        raise HTTPException(404, detail=f"run {run.id} has no artifact {name!r}")
    path = Path(art.path).resolve()
    root = Path(settings.artifacts_dir).resolve()
    if not path.is_relative_to(root):
        raise HTTPException(403, detail=f"artifact {name!r} lies outside the artifacts folder; not served")
    if not path.is_file():
        raise HTTPException(410, detail=f"artifact {name!r} was recorded but its file {path.name} is gone")
    return FileResponse(path, filename=path.name)


@router.get("/log", response_class=PlainTextResponse)
def read_log(
    run: RunDep, settings: SettingsDep, tail: Annotated[int, Query(ge=1, le=100_000)] = 200
) -> PlainTextResponse:
    """The last lines of the run's worker log."""
    return PlainTextResponse(log_tail(settings.run_dir(run.id or 0) / "run.log", tail))
