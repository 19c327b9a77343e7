"""The worker's Sink: batches the core's metrics, episodes and progress into SQLite.

The core calls ``metric``/``episode``/``progress``/``artifact`` as often as it likes; they only
append to memory. A flush, at most every ``flush_s`` seconds (a background thread makes sure one
happens even when the core goes quiet) or when ``max_batch`` points are waiting, writes everything
in one short ``BEGIN IMMEDIATE`` transaction with one event per kind for SSE. Episode frames go to
``<run_dir>/episodes/<phase>-<index>.npz`` and only their path is stored. A "database is locked"
error (should the 30 s busy timeout ever run out) is counted and the batch retried, never dropped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError

from april.metrics import EpisodeRecord
from server import crud
from server.db import write_session
from server.models import Episode

log = logging.getLogger(__name__)


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file, read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _coalesce(
    older: list[tuple[str, float, str]], newer: list[tuple[str, float, str]]
) -> list[tuple[str, float, str]]:
    """``older + newer`` with each run of one phase cut to its last update (phases keep their order)."""
    out = list(older)
    for update in newer:
        if out and out[-1][0] == update[0]:
            out[-1] = update
        else:
            out.append(update)
    return out


class DBSink:
    """A :class:`april.metrics.Sink` that writes one run's reports to the database in batches."""

    def __init__(
        self,
        engine: Engine,
        run_id: int,
        run_dir: Path,
        *,
        flush_s: float = 0.1,
        max_batch: int = 2000,
        background: bool = True,
        replace_upto: int | None = None,
    ) -> None:
        self.engine, self.run_id, self.run_dir = engine, run_id, Path(run_dir)
        # A resumed attempt: a point at a step <= this (the evaluate phase redone at the checkpoint's
        # last iteration) replaces the one an earlier attempt stored, in the table and in the event log.
        self.replace_upto = replace_upto
        self.flush_s, self.max_batch = flush_s, max_batch
        self.locked_errors = 0
        self.points_written = 0
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._metrics: list[tuple[str, float, int, float]] = []
        self._episodes: list[dict[str, Any]] = []
        self._artifacts: list[tuple[str, Path]] = []
        # the last update of each phase since the last flush, in order: a fast phase that starts
        # and ends between two flushes is still written (and streamed) once
        self._progress: list[tuple[str, float, str]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(target=self._flusher, name=f"dbsink-{run_id}", daemon=True)
            self._thread.start()

    # --- the Sink protocol ---------------------------------------------------------------------
    def metric(self, key: str, value: float, step: int) -> None:
        with self._lock:
            self._metrics.append((key, float(value), int(step), time.time()))
            full = len(self._metrics) >= self.max_batch
        if full:
            self.flush()

    def episode(self, record: EpisodeRecord) -> None:
        frames_path = None
        if record.frames is not None:
            folder = self.run_dir / "episodes"
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{record.phase}-{record.index}.npz"
            np.savez_compressed(path, frames=np.asarray(record.frames, dtype=np.uint8))
            frames_path = str(path)
        row = {
            "phase": record.phase,
            "index": int(record.index),
            "length": int(record.length),
            "success": bool(record.success),
            "data": json.dumps(record.to_json()),
            "frames_path": frames_path,
        }
        with self._lock:
            self._episodes.append(row)

    def artifact(self, name: str, path: Path) -> None:
        with self._lock:
            self._artifacts.append((name, Path(path)))
        self.flush()  # artifacts are rare and the UI wants them at once

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        with self._lock:
            self._progress = _coalesce(self._progress, [(phase, float(fraction), message)])

    # --- batching --------------------------------------------------------------------------------
    def _flusher(self) -> None:
        while not self._stop.wait(self.flush_s):
            try:
                self.flush()
            except Exception:  # the main thread's next flush reports it
                log.exception("background flush of run %d failed", self.run_id)

    def flush(self) -> None:
        """Write everything waiting in one short transaction (retried on a locked database)."""
        with self._flush_lock:  # one writer at a time; the core keeps appending meanwhile
            with self._lock:
                metrics, self._metrics = self._metrics, []
                episodes, self._episodes = self._episodes, []
                artifacts, self._artifacts = self._artifacts, []
                progress, self._progress = self._progress, []
            if not (metrics or episodes or artifacts or progress):
                return
            arts = []
            for name, path in artifacts:
                if path.is_file():
                    arts.append((name, path, path.stat().st_size, sha256_file(path)))
                else:
                    log.error("run %d: artifact %r: no file at %s; not recorded", self.run_id, name, path)
            try:
                self._write_retrying(metrics, episodes, arts, progress)
            except BaseException:  # put the batch back: a later flush (or close) retries it
                with self._lock:
                    self._metrics[:0] = metrics
                    self._episodes[:0] = episodes
                    self._artifacts[:0] = artifacts
                    self._progress = _coalesce(progress, self._progress)
                raise
            self.points_written += len(metrics)

    def _write_retrying(
        self,
        metrics: list[tuple[str, float, int, float]],
        episodes: list[dict[str, Any]],
        arts: list[tuple[str, Path, int, str]],
        progress: list[tuple[str, float, str]],
    ) -> None:
        for attempt in range(1000):
            try:
                self._write(metrics, episodes, arts, progress)
                return
            except OperationalError as e:
                if "locked" not in str(e) and "busy" not in str(e):
                    raise
                self.locked_errors += 1
                log.warning("run %d: database locked (attempt %d), retrying", self.run_id, attempt + 1)
                time.sleep(min(0.05 * (attempt + 1), 1.0))
        raise RuntimeError(f"run {self.run_id}: database stayed locked through 1000 attempts")

    def _write(
        self,
        metrics: list[tuple[str, float, int, float]],
        episodes: list[dict[str, Any]],
        arts: list[tuple[str, Path, int, str]],
        progress: list[tuple[str, float, str]],
    ) -> None:
        with write_session(self.engine) as session:
            crud.add_metrics(session, run_id=self.run_id, points=metrics, replace_upto=self.replace_upto)
            for row in episodes:
                session.add(Episode(run_id=self.run_id, **row))
            if episodes:
                phases = sorted({e["phase"] for e in episodes})
                crud.add_event(
                    session,
                    run_id=self.run_id,
                    kind="episode",
                    data={"run_id": self.run_id, "count": len(episodes), "phases": phases},
                )
            for name, path, size, digest in arts:
                crud.upsert_artifact(
                    session, run_id=self.run_id, name=name, path=str(path), size=size, sha256=digest
                )
            for phase, fraction, message in progress:
                crud.update_progress(
                    session, run_id=self.run_id, phase=phase, fraction=fraction, message=message
                )

    def close(self) -> None:
        """Stop the background thread and write what is left."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        self.flush()
