"""The worker's Sink: batches the core's metrics, episodes and progress into a :class:`RunStore`.

The core calls ``metric``/``episode``/``progress``/``artifact`` as often as it likes; they only
append to memory. A flush, at most every ``flush_s`` seconds (a background thread makes sure one
happens even when the core goes quiet) or when ``max_batch`` points are waiting, hands everything to
the store as :class:`~server.store.Batch` es: one transaction each on the dashboard's SQLite
(:class:`~server.store.SQLStore`, a local worker) or one sequence-numbered request each to the
ingestion API (:class:`~server.jobs.http_store.HTTPStore`, a worker anywhere). Episode frames go to
``<run_dir>/episodes/<phase>-<index>.npz`` (uploaded first over HTTP) and only their name is stored.

- A "database is locked" error (should the 30 s busy timeout ever run out) is counted and the batch
  retried, never dropped; any other failed write puts the batch back for the next flush.
- An HTTP store retries with backoff itself; one that gives up (the dashboard stayed away, or
  refused the run's token) raises :class:`ReportError`, kept: the core's next call raises it, and the
  run fails with that message.
- The buffer is bounded: past ``max_buffer`` points the core's own ``metric`` call flushes (and so
  waits while the store retries).
- ``stop_on_cancel``: once the store says a cancel was requested, the core's next call raises
  :class:`RunStopped` (how a worker on another machine learns of a cancel).
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError

from april.metrics import EpisodeRecord
from server.models import EpisodeIn, MetricPoint, ProgressIn
from server.store import ArtifactRow, Batch, RunStore, SQLStore, sha256_file

log = logging.getLogger(__name__)

__all__ = ["DBSink", "ReportError", "RunStopped", "StoreSink", "sha256_file"]

MAX_EPISODES_PER_BATCH = 16  # a request stays far below the dashboard's 1 MiB body limit


class RunStopped(BaseException):
    """The run was stopped from outside (SIGTERM, a cancel the store reported): flush and exit."""


class ReportError(RuntimeError):
    """The store cannot take the run's reports any more (gave up retrying, or refused them)."""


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


class StoreSink:
    """A :class:`april.metrics.Sink` that writes one run's reports to a :class:`RunStore` in batches."""

    def __init__(
        self,
        store: RunStore,
        run_dir: Path,
        *,
        flush_s: float = 0.1,
        max_batch: int = 2000,
        max_buffer: int = 200_000,
        background: bool = True,
        replace_upto: int | None = None,
        stop_on_cancel: bool = False,
    ) -> None:
        self.store, self.run_id, self.run_dir = store, store.run_id, Path(run_dir)
        # A resumed attempt: a point at a step <= this (the evaluate phase redone at the checkpoint's
        # last iteration) replaces the one an earlier attempt stored, in the table and in the event log.
        self.replace_upto = replace_upto
        self.flush_s, self.max_batch, self.max_buffer = flush_s, max_batch, max_buffer
        self.stop_on_cancel = stop_on_cancel
        self.locked_errors = 0
        self.points_written = 0
        self.episodes_written = 0
        self.artifact_names: set[str] = set()  # distinct artifacts recorded
        self.cancel_requested = False
        self.error: BaseException | None = None  # a ReportError from a background flush, raised next
        self._lock = threading.Lock()
        self._flush_lock = threading.Lock()
        self._metrics: list[MetricPoint] = []
        self._episodes: list[EpisodeIn] = []
        self._artifacts: list[tuple[str, Path]] = []
        # the last update of each phase since the last flush, in order: a fast phase that starts
        # and ends between two flushes is still written (and streamed) once
        self._progress: list[tuple[str, float, str]] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if background:
            self._thread = threading.Thread(target=self._flusher, name=f"sink-{self.run_id}", daemon=True)
            self._thread.start()

    def _check(self) -> None:
        """Raise what the core must hear: a store that gave up, or a cancel."""
        if self.error is not None:
            raise self.error
        if self.stop_on_cancel and self.cancel_requested:
            raise RunStopped(f"run {self.run_id}: cancel requested on the dashboard")

    # --- the Sink protocol ---------------------------------------------------------------------
    def metric(self, key: str, value: float, step: int) -> None:
        self._check()
        with self._lock:
            self._metrics.append(MetricPoint(key, int(step), float(value), time.time()))
            waiting = len(self._metrics)
        if waiting >= self.max_batch and (self._thread is None or waiting >= self.max_buffer):
            self.flush()  # no background writer, or it is stuck retrying: the core waits here

    def episode(self, record: EpisodeRecord) -> None:
        self._check()
        frames = None
        if record.frames is not None:
            folder = self.run_dir / "episodes"
            folder.mkdir(parents=True, exist_ok=True)
            frames = f"episodes/{record.phase}-{record.index}.npz"
            np.savez_compressed(self.run_dir / frames, frames=np.asarray(record.frames, dtype=np.uint8))
        row = EpisodeIn(phase=record.phase, index=int(record.index), length=int(record.length),
                        success=bool(record.success), data=record.to_json(), frames=frames)  # fmt: skip
        with self._lock:
            self._episodes.append(row)

    def artifact(self, name: str, path: Path) -> None:
        self._check()
        with self._lock:
            self._artifacts.append((name, Path(path)))
        self.flush()  # artifacts are rare and the UI wants them at once

    def progress(self, phase: str, fraction: float, message: str = "") -> None:
        self._check()
        with self._lock:
            self._progress = _coalesce(self._progress, [(phase, float(fraction), message)])

    # --- batching --------------------------------------------------------------------------------
    def _flusher(self) -> None:
        while not self._stop.wait(self.flush_s):
            try:
                self.flush()
            except ReportError as e:  # kept: the core's next call raises it
                self.error = e
                log.error("run %d: %s", self.run_id, e)
                return
            except Exception:  # the main thread's next flush reports it
                log.exception("background flush of run %d failed", self.run_id)

    def _take(
        self,
    ) -> tuple[list[MetricPoint], list[EpisodeIn], list[tuple[str, Path]], list[tuple[str, float, str]]]:
        with self._lock:
            metrics, self._metrics = self._metrics[: self.max_batch], self._metrics[self.max_batch :]
            episodes = self._episodes[:MAX_EPISODES_PER_BATCH]
            self._episodes = self._episodes[MAX_EPISODES_PER_BATCH:]
            artifacts, self._artifacts = self._artifacts, []
            progress, self._progress = self._progress, []
        return metrics, episodes, artifacts, progress

    def _put_back(self, metrics: list[MetricPoint], episodes: list[EpisodeIn],
                  artifacts: list[tuple[str, Path]], progress: list[tuple[str, float, str]]) -> None:  # fmt: skip
        with self._lock:
            self._metrics[:0] = metrics
            self._episodes[:0] = episodes
            self._artifacts[:0] = artifacts
            self._progress = _coalesce(progress, self._progress)

    def flush(self) -> None:
        """Hand everything waiting to the store, one batch at a time (retried on a locked database)."""
        with self._flush_lock:  # one writer at a time; the core keeps appending meanwhile
            if self.error is not None:
                raise self.error
            # Files the run folder holds now are opened before the reports are taken, so a checkpoint
            # reaches the store only after every point reported before it was written (HTTP only).
            prepared = self.store.prepare_sync() if hasattr(self.store, "prepare_sync") else None
            try:
                while True:
                    metrics, episodes, artifacts, progress = self._take()
                    if not (metrics or episodes or artifacts or progress):
                        break
                    try:
                        batch = self._batch(metrics, episodes, artifacts, progress)
                        self._write_retrying(batch)
                    except ReportError as e:
                        self.error = e
                        raise
                    except BaseException:  # put the batch back: a later flush (or close) retries it
                        self._put_back(metrics, episodes, artifacts, progress)
                        raise
                    self.points_written += len(metrics)
                    self.episodes_written += len(batch.episodes)
                    self.artifact_names.update(a.name for a in batch.artifacts)
                if prepared is not None:
                    self.store.finish_sync(prepared)  # type: ignore[attr-defined]  # only a store that prepared a sync has it
                    prepared = None
            except ReportError as e:
                self.error = e
                raise
            finally:
                if prepared is not None:
                    self.store.discard_sync(prepared)  # type: ignore[attr-defined]  # as finish_sync

    def _batch(self, metrics: list[MetricPoint], episodes: list[EpisodeIn],
               artifacts: list[tuple[str, Path]], progress: list[tuple[str, float, str]]) -> Batch:  # fmt: skip
        for ep in episodes:  # their frames first: the batch names them
            if ep.frames and (self.run_dir / ep.frames).is_file():
                self.store.put_file(ep.frames, self.run_dir / ep.frames)
        arts: list[ArtifactRow] = []
        for name, path in artifacts:
            if path.is_file():
                arts.append(self.store.put_file(name, path))
            else:
                log.error("run %d: artifact %r: no file at %s; not recorded", self.run_id, name, path)
        return Batch(metrics=metrics, episodes=episodes, artifacts=arts, replace_upto=self.replace_upto,
                     progress=[ProgressIn(phase=p, fraction=min(max(f, 0.0), 1.0), message=m[:2000])
                               for p, f, m in progress])  # fmt: skip

    def _write_retrying(self, batch: Batch) -> None:
        for attempt in range(1000):
            try:
                if self.store.write(batch):
                    self.cancel_requested = True
                return
            except OperationalError as e:
                if "locked" not in str(e) and "busy" not in str(e):
                    raise
                self.locked_errors += 1
                log.warning("run %d: database locked (attempt %d), retrying", self.run_id, attempt + 1)
                time.sleep(min(0.05 * (attempt + 1), 1.0))
        raise RuntimeError(f"run {self.run_id}: database stayed locked through 1000 attempts")

    def close(self) -> None:
        """Stop the background thread and write what is left."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5)
        self.flush()


class DBSink(StoreSink):
    """A :class:`StoreSink` on the dashboard's own database (a local worker, ``april reproduce``)."""

    def __init__(self, engine: Engine, run_id: int, run_dir: Path, **kwargs: Any) -> None:
        self.engine = engine
        super().__init__(SQLStore(engine, run_id, run_dir), run_dir, **kwargs)
