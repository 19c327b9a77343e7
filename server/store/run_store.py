"""The store boundary: what a worker does to its run, whichever side of the network it is on.

A worker (``server.jobs.worker``) and its sink (``server.jobs.sink.StoreSink``) speak only the
:class:`RunStore` protocol: read the run's config, drop what a resumed attempt will redo, write
batches of metric points, episodes, progress and artifact records, put and fetch the run folder's
files, and report the outcome. Two implementations:

- :class:`SQLStore` (here): the dashboard's SQLite file, through :mod:`server.store.crud` (the one module
  that holds SQL). The local executor's workers use it, and so does the ingestion API: a batch that
  arrives over HTTP is applied by the same :func:`apply_batch` a local worker's sink calls.
- :class:`server.jobs.http_store.HTTPStore`: the ingestion API of a dashboard anywhere, for workers
  with no access to its disk (Ray). Batches carry sequence numbers, so a retried batch is stored once.

Run tokens (the ingestion API's credential) are made here: ``<run id>.<attempt>.<secret>``, issued
when the dispatcher hands an attempt to an executor; only their sha256 is stored, on the run row.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import secrets
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from sqlalchemy import Engine

from server.models import EpisodeIn, MetricPoint, ProgressIn, RunStart, RunStatus
from server.store import crud
from server.store.db import read_session, write_session

log = logging.getLogger(__name__)

# Files of a run folder a resumed attempt never needs (the worker lock is per machine; episode frames
# belong to the episodes a resume drops).
NOT_FETCHED = (".worker.lock",)
NOT_FETCHED_DIRS = ("episodes",)


# --- run tokens -------------------------------------------------------------------------------
def make_run_token(run_id: int, attempt: int) -> str:
    """A fresh ingestion token for one attempt of one run."""
    return f"{run_id}.{attempt}.{secrets.token_urlsafe(32)}"


def hash_token(token: str) -> str:
    """What the run row keeps of a token: its sha256 (hex)."""
    return hashlib.sha256(token.encode("utf-8", errors="replace")).hexdigest()


def token_matches(token: str, token_hash: str | None) -> bool:
    return token_hash is not None and hmac.compare_digest(hash_token(token), token_hash)


def parse_run_token(token: str) -> tuple[int, int] | None:
    """``(run id, attempt)`` a token names, or None when it is not shaped like a run token."""
    parts = token.split(".", 2)
    if len(parts) != 3 or not parts[0].isdigit() or not parts[1].isdigit() or len(parts[0]) > 18:
        return None
    return int(parts[0]), int(parts[1][:18])


# --- what a batch holds -----------------------------------------------------------------------
@dataclass(frozen=True)
class ArtifactRow:
    """An artifact to record: its name, where its bytes are (on the store's side), size, sha256."""

    name: str
    path: str
    size: int
    sha256: str


@dataclass
class Batch:
    """One write of a sink: everything it collected since the last one, in one transaction."""

    seq: int | None = None  # numbered by HTTP sinks (a retry is stored once); None: applied as is
    metrics: list[MetricPoint] = field(default_factory=list)
    episodes: list[EpisodeIn] = field(default_factory=list)
    progress: list[ProgressIn] = field(default_factory=list)
    artifacts: list[ArtifactRow] = field(default_factory=list)
    replace_upto: int | None = None

    def empty(self) -> bool:
        return not (self.metrics or self.episodes or self.progress or self.artifacts)


class RunStore(Protocol):
    """What a worker may do to its run (see the module doc)."""

    run_id: int

    def start(self) -> RunStart:
        """The run's config and the attempt this worker executes."""
        ...

    def fetch_files(self, run_dir: Path) -> list[str]:
        """Put the run folder's files (checkpoint, fitted models, log) into ``run_dir`` for a resume;
        return their names."""
        ...

    def resume(self, after: int, keep_fits_upto: int | None = None) -> int:
        """Drop what the run reported past step ``after`` (the checkpoint's iteration) and its
        episodes, but the fit phases' rows up to ``keep_fits_upto`` (:func:`server.store.crud.forget_after`);
        return how many metric points went."""
        ...

    def write(self, batch: Batch) -> bool:
        """Store a batch; return whether a cancel was requested for the run."""
        ...

    def put_file(self, name: str, path: Path) -> ArtifactRow:
        """Make the file at ``path`` the run folder's ``name`` (upload it, or find it in place)."""
        ...

    def finish(self, *, final: dict[str, float] | None = None, error: str | None = None) -> None:
        """The worker's outcome: succeeded with ``final``, or failed with ``error``."""
        ...

    def close(self) -> None: ...


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_row(name: str, path: Path) -> ArtifactRow:
    return ArtifactRow(name, str(path), path.stat().st_size, sha256_file(path))


def episode_row(ep: EpisodeIn, run_dir: Path) -> dict[str, Any]:
    """An episode as :func:`server.store.crud.add_episodes` stores it (frames: a path in the run folder)."""
    return {"phase": ep.phase, "index": ep.index, "length": ep.length, "success": ep.success,
            "data": json.dumps(ep.data), "frames_path": str(run_dir / ep.frames) if ep.frames else None}  # fmt: skip


def apply_batch(
    session: Any, *, run_id: int, run_dir: Path, batch: Batch, resume_after: int | None = None
) -> None:
    """Store a batch in the caller's write transaction: the one path every report takes, from a local
    sink (:class:`SQLStore`) or over HTTP (the ingestion route). Artifact paths are the caller's to
    confine (the route records ``run_dir / name``)."""
    if resume_after is not None:
        crud.forget_after(session, run_id=run_id, after=resume_after)
    crud.add_metrics(session, run_id=run_id, points=batch.metrics, replace_upto=batch.replace_upto)
    crud.add_episodes(session, run_id=run_id, rows=[episode_row(e, run_dir) for e in batch.episodes])
    for a in batch.artifacts:
        crud.upsert_artifact(session, run_id=run_id, name=a.name, path=a.path, size=a.size, sha256=a.sha256)
    for p in batch.progress:
        crud.update_progress(session, run_id=run_id, phase=p.phase, fraction=p.fraction, message=p.message)


def finish_run(
    session: Any, *, run_id: int, final: Mapping[str, float | None] | None, error: str | None
) -> bool:
    """``succeeded`` with ``final`` (or ``failed`` with ``error``) if the run is still running."""
    if error is not None:
        moved = crud.set_status(session, run_id=run_id, status=RunStatus.failed, error=error,
                                only_from=[RunStatus.running])  # fmt: skip
    else:
        clean = {k: float(v) if v is not None else float("nan") for k, v in (final or {}).items()}
        moved = crud.set_status(session, run_id=run_id, status=RunStatus.succeeded, final=clean,
                                only_from=[RunStatus.running])  # fmt: skip
    return moved is not None


class SQLStore:
    """:class:`RunStore` over the dashboard's database and run folder (a local worker's)."""

    def __init__(self, engine: Engine, run_id: int, run_dir: Path, *, owns_engine: bool = False) -> None:
        self.engine, self.run_id, self.run_dir = engine, run_id, Path(run_dir)
        self.owns_engine = owns_engine  # dispose it at close (a worker's own engine)
        self.cancel_requested = False

    def start(self) -> RunStart:
        with read_session(self.engine) as session:
            run = crud.get_run(session, run_id=self.run_id)
            if run is None:
                raise LookupError(f"run {self.run_id} does not exist")
            return RunStart(run_id=self.run_id, attempt=run.attempts, config=json.loads(run.config),
                            ingest_seq=run.ingest_seq)  # fmt: skip

    def fetch_files(self, run_dir: Path) -> list[str]:
        return []  # the run folder is this machine's: nothing to fetch

    def resume(self, after: int, keep_fits_upto: int | None = None) -> int:
        with write_session(self.engine) as session:
            return crud.forget_after(session, run_id=self.run_id, after=after, keep_fits_upto=keep_fits_upto)

    def write(self, batch: Batch) -> bool:
        with write_session(self.engine) as session:
            apply_batch(session, run_id=self.run_id, run_dir=self.run_dir, batch=batch)
            run = crud.get_run(session, run_id=self.run_id)
            self.cancel_requested = bool(run is not None and run.cancel_requested)
        return self.cancel_requested

    def put_file(self, name: str, path: Path) -> ArtifactRow:
        return file_row(name, Path(path))

    def finish(self, *, final: dict[str, float] | None = None, error: str | None = None) -> None:
        with write_session(self.engine) as session:
            finish_run(session, run_id=self.run_id, final=final, error=error)

    def close(self) -> None:
        if self.owns_engine:
            self.engine.dispose()


def run_files(run_dir: Path) -> list[tuple[str, Path]]:
    """The files of a run folder a resume fetches: ``(name relative to the folder, path)``."""
    out: list[tuple[str, Path]] = []
    if not run_dir.is_dir():
        return out
    for root, dirs, files in os.walk(run_dir):
        rel_root = Path(root).relative_to(run_dir)
        if rel_root == Path("."):
            dirs[:] = [d for d in dirs if d not in NOT_FETCHED_DIRS]
        for f in sorted(files):
            if f in NOT_FETCHED or f.endswith((".tmp", ".part")):
                continue
            out.append(((rel_root / f).as_posix(), Path(root) / f))
    return sorted(out)
