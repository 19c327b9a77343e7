"""A run's reported episodes: summaries, one trajectory, its frames (.npz).

A frames file is checked before it is served (it opens as an .npz holding a ``frames`` uint8 array of
four dimensions; the verdict is cached per file version), so a file damaged on disk answers 409 naming
the file and what to do, rather than 200 with bytes the page and the viewer cannot read.
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path
from typing import Annotated

import numpy as np
from fastapi import APIRouter, HTTPException, Query
from fastapi import Path as PathParam
from fastapi.responses import FileResponse

from server.api.deps import INT64_MAX, RunDep, SessionDep, SettingsDep
from server.models import Episode, EpisodePublic
from server.store import crud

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
    e = crud.get_episode(session, run_id=run_id, episode_id=episode_id)
    if e is None:
        raise HTTPException(404, detail=f"episode {episode_id} of run {run_id} not found")
    return e


@router.get("/{episode_id}")
def read_episode(run: RunDep, episode_id: EpisodeId, session: SessionDep) -> EpisodePublic:
    """One episode with its trajectory."""
    return _public(_episode(session, run.id or 0, episode_id), True)


@router.get("/{episode_id}/frames", response_class=FileResponse)
def read_frames(
    run: RunDep, episode_id: EpisodeId, session: SessionDep, settings: SettingsDep
) -> FileResponse:
    """The episode's observation frames as an .npz (array ``frames``, (T+1, H, W, 3 · views) uint8)."""
    e = _episode(session, run.id or 0, episode_id)
    if not e.frames_path or not Path(e.frames_path).is_file():
        raise HTTPException(404, detail=f"episode {episode_id} of run {run.id} kept no frames")
    root = Path(settings.artifacts_dir).resolve()
    path = Path(e.frames_path).resolve()
    if not path.is_relative_to(root):
        raise HTTPException(403, detail=f"episode {episode_id}: frames lie outside the artifacts folder")
    try:
        st = path.stat()
    except FileNotFoundError:  # removed since the check above
        raise HTTPException(404, detail=f"episode {episode_id} of run {run.id} kept no frames") from None
    why = frames_problem(str(path), (st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns))
    if why is not None:
        name = path.relative_to(root)
        raise HTTPException(
            409,
            detail=f"episode {episode_id} of run {run.id}: its frames file {name} is damaged ({why}). "
            f"Its trajectory is still served (GET /api/runs/{run.id}/episodes/{episode_id}) and the 3-D "
            "viewer renders the episode from it once the damaged file is removed; restore the file from "
            "a copy to get the recorded frames back.",
        )
    return FileResponse(
        e.frames_path, media_type="application/octet-stream", filename=Path(e.frames_path).name
    )


@lru_cache(maxsize=512)
def frames_problem(path: str, version: tuple[int, int, int, int]) -> str | None:
    """Why the file at ``path`` is not an episode's frames, or None; ``version`` (inode, size, mtime,
    ctime) keys the cache, so a file written again is checked again."""
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                return "it is a bare array, not an .npz"
            if "frames" not in z.files:
                return f"it holds no 'frames' array (arrays: {', '.join(z.files) or 'none'})"
            frames = z["frames"]  # reads and decompresses the whole array: a CRC or zlib error shows here
    except Exception as err:  # noqa: BLE001 - any failure to parse is the file's damage, never a 500
        return f"it cannot be read as an .npz: {type(err).__name__}: {str(err)[:200]}"
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[0] < 1:
        return f"its 'frames' array is {frames.dtype} {tuple(frames.shape)}, not (T+1, H, W, 3 · views) uint8"
    return None
