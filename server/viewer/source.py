"""Where the viewer reads runs, episodes and artifacts: the server's database.

:class:`DatabaseSource` reads the dashboard's own tables through ``server.store.crud`` (read-only
sessions, so it never blocks a writer): a run's config JSON, its episodes (the
``EpisodeRecord`` JSON in ``episode.data``, frames in the ``.npz`` at ``episode.frames_path``),
and its artifacts by name (``perception.pt``, ``gp.pt``). Any object with :class:`Source`'s
methods will do (the tests' ``MemorySource`` in ``tests/support/viewer.py`` holds them in memory).
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from april.config import RunConfig
from april.metrics import EpisodeRecord
from server.jobs.sink import DBSink
from server.store import crud
from server.store.db import make_engine, read_session

log = logging.getLogger(__name__)

PERCEPTION_ARTIFACT = "perception.pt"
GP_ARTIFACT = "gp.pt"
VIEWABLE_PHASES = ("eval", "test", "live", "sim", "explore", "imagined")  # the order the picker lists them


@dataclass(frozen=True)
class RunInfo:
    """A run as the viewer's picker shows it."""

    id: int
    name: str
    status: str
    config: RunConfig

    @property
    def label(self) -> str:
        p = self.config.perception
        return f"#{self.id} {self.name} · {self.config.env.name.value} · {self.config.input.value} · n={p.n} m={p.m}"


@dataclass(frozen=True)
class EpisodeInfo:
    """An episode row: which run, phase, index, length and whether it succeeded."""

    id: int
    run_id: int
    phase: str
    index: int
    length: int
    success: bool

    @property
    def label(self) -> str:
        mark = "✓" if self.success else "✗"
        return f"{self.phase} #{self.index} · {self.length} steps {mark}"


def record_from_json(data: dict[str, Any], frames: np.ndarray | None = None) -> EpisodeRecord:
    """An :class:`EpisodeRecord` from its ``to_json()`` dict (unknown keys from newer schemas are kept
    out, missing optional ones take their defaults)."""
    known = {f.name for f in fields(EpisodeRecord)}
    kwargs = {k: v for k, v in data.items() if k in known and k != "frames"}
    return EpisodeRecord(**kwargs, frames=frames)


class ViewerSource(Protocol):
    """What the viewer needs to read."""

    def runs(self) -> list[RunInfo]: ...

    def run(self, run_id: int) -> RunInfo | None: ...

    def episodes(self, run_id: int) -> list[EpisodeInfo]: ...

    def episode(self, episode_id: int) -> EpisodeRecord: ...

    def artifact(self, run_id: int, name: str) -> Path | None: ...

    def record_episode(self, run_id: int, record: EpisodeRecord) -> int:
        """Store ``record`` as one of the run's episodes (the viewer's live episodes); its id."""
        ...


def default_episode(eps: list[EpisodeInfo]) -> EpisodeInfo | None:
    """The episode to open when none is asked for: the first (in :func:`sort_episodes` order) with
    more than one step, else the longest; a 1-step episode shows nothing moving."""
    if not eps:
        return None
    return next((e for e in eps if e.length > 1), max(eps, key=lambda e: e.length))


def sort_episodes(eps: list[EpisodeInfo]) -> list[EpisodeInfo]:
    """Test episodes first (the ones the metric is computed on), then the other phases."""

    def key(e: EpisodeInfo) -> tuple[int, int, int]:
        rank = VIEWABLE_PHASES.index(e.phase) if e.phase in VIEWABLE_PHASES else len(VIEWABLE_PHASES)
        return rank, e.index, e.id

    return sorted(eps, key=key)


class DatabaseSource:
    """Reads the dashboard's SQLite database through ``server.store.crud`` (see module doc)."""

    def __init__(self, database_url: str, artifacts_dir: str | Path | None = None) -> None:
        self.engine = make_engine(database_url)
        self.artifacts_dir = Path(artifacts_dir) if artifacts_dir else None

    def _info(self, row: Any) -> RunInfo:
        return RunInfo(
            id=int(row.id),
            name=row.name,
            status=str(row.status),
            config=RunConfig.model_validate_json(row.config),
        )

    def runs(self) -> list[RunInfo]:
        with read_session(self.engine) as s:
            rows, _ = crud.list_runs(s, limit=500)
            return [self._info(r) for r in rows]

    def run(self, run_id: int) -> RunInfo | None:
        with read_session(self.engine) as s:
            row = crud.get_run(s, run_id=run_id)
            return None if row is None else self._info(row)

    def episodes(self, run_id: int) -> list[EpisodeInfo]:
        with read_session(self.engine) as s:
            rows = crud.list_episodes(s, run_id=run_id, limit=10_000)
            eps = [
                EpisodeInfo(int(r.id), int(r.run_id), r.phase, int(r.index), int(r.length), bool(r.success))
                for r in rows
            ]
        return sort_episodes(eps)

    def episode(self, episode_id: int) -> EpisodeRecord:
        with read_session(self.engine) as s:
            row = crud.get_episode(s, episode_id=episode_id)
            if row is None:
                raise KeyError(f"viewer: no episode with id {episode_id}; pick one from the run's list")
            data, frames_path = json.loads(row.data), row.frames_path
        frames = None
        if frames_path:
            p = self._resolve(frames_path)
            if p.exists():
                with np.load(p) as z:
                    frames = np.asarray(z["frames"], dtype=np.uint8)
            else:
                log.warning("viewer: episode %d frames file %s is missing; rendering instead", episode_id, p)
        return record_from_json(data, frames)

    def artifact(self, run_id: int, name: str) -> Path | None:
        with read_session(self.engine) as s:
            art = crud.get_artifact(s, run_id=run_id, name=name)
            path = None if art is None else self._resolve(art.path)
        return path if path is not None and path.exists() else None

    def record_episode(self, run_id: int, record: EpisodeRecord) -> int:
        """Written by the server's own sink (:class:`server.jobs.sink.DBSink`): the row, its frames'
        ``.npz`` in the run folder and the ``episode`` event the Run page refreshes on."""
        if self.artifacts_dir is None:
            raise RuntimeError("viewer: no artifacts folder to store the episode's frames in")
        sink = DBSink(self.engine, run_id, self.artifacts_dir / str(run_id), background=False)
        try:
            sink.episode(record)
        finally:
            sink.close()
        with read_session(self.engine) as s:
            rows = crud.list_episodes(s, run_id=run_id, phase=record.phase, limit=10_000)
            ids = [int(r.id) for r in rows if int(r.index) == record.index]
        if not ids:
            raise RuntimeError(
                f"viewer: the {record.phase} episode #{record.index} of run {run_id} was not stored"
            )
        return max(ids)

    def _resolve(self, path: str) -> Path:
        p = Path(path)
        if not p.is_absolute() and self.artifacts_dir is not None:
            p = self.artifacts_dir / p
        return p
