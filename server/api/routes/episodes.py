"""A run's reported episodes: summaries, one trajectory, its frames (.npz)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from server import crud
from server.api.deps import INT64_MAX, RunDep, SessionDep, SettingsDep
from server.models import Episode, EpisodePublic

router = APIRouter(prefix="/runs/{run_id}/episodes", tags=["episodes"])

EpisodeId = Annotated[int, PathParam(ge=1, le=INT64_MAX, description="An episode id.")]


def _public(e: Episode, trajectory: bool) -> EpisodePublic:
    return EpisodePublic(
        id=e.id or 0, run_id=e.run_id, phase=e.phase, index=e.index, length=e.length, success=e.success,
        frames_path=e.frames_path, trajectory=json.loads(e.data) if trajectory else None,
    )  # fmt: skip


@router.get("")
def list_episodes(
    run: RunDep,
    session: SessionDep,
    phase: str | None = None,
    trajectory: Annotated[bool, Query(description="Include each episode's full trajectory.")] = False,
    offset: Annotated[int, Query(ge=0, le=INT64_MAX)] = 0,
    limit: Annotated[int, Query(ge=1, le=1000)] = 100,
) -> list[EpisodePublic]:
    """A run's episodes in report order."""
    rows = crud.list_episodes(session, run_id=run.id or 0, phase=phase, offset=offset, limit=limit)
    return [_public(e, trajectory) for e in rows]


def _episode(session: SessionDep, run_id: int, episode_id: int) -> Episode:
    e = session.get(Episode, episode_id)
    if e is None or e.run_id != run_id:
        raise HTTPException(404, detail=f"episode {episode_id} of run {run_id} not found")
    return e


@router.get("/{episode_id}")
def read_episode(run: RunDep, episode_id: EpisodeId, session: SessionDep) -> EpisodePublic:
    """One episode with its trajectory."""
    return _public(_episode(session, run.id or 0, episode_id), True)


@router.get("/{episode_id}/frames", response_class=FileResponse)
def read_frames(run: RunDep, episode_id: EpisodeId, session: SessionDep, settings: SettingsDep) -> FileResponse:
    """The episode's observation frames as an .npz (array ``frames``, (T+1, H, W, 3 · views) uint8)."""
    e = _episode(session, run.id or 0, episode_id)
    if not e.frames_path or not Path(e.frames_path).is_file():
        raise HTTPException(404, detail=f"episode {episode_id} of run {run.id} kept no frames")
    if not Path(e.frames_path).resolve().is_relative_to(Path(settings.artifacts_dir).resolve()):
        raise HTTPException(403, detail=f"episode {episode_id}: frames lie outside the artifacts folder")
    return FileResponse(
        e.frames_path, media_type="application/octet-stream", filename=Path(e.frames_path).name
    )
