"""`april reproduce` → the dashboard's database: every (row, seed) it produces becomes a run.

:class:`ReproduceStore` is the ``store`` :func:`april.reproduce.run_table` takes (the core never
imports this module; the CLI does, unless ``--no-db``). Per (row, seed) it makes one run in group
``reproduce-table<N>`` (``-<tag>`` for a variant, ``-quick`` for ``--quick``), created ``running`` with executor
``reproduce`` and never queued, so no dispatcher picks it up (nor re-queues it at a restart, see
:func:`server.store.crud.interrupt_orphans`). Its folder is ``<artifacts_dir>/<id>``, the server's own
layout, so the run page, artifacts and the 3-D viewer work as for a dashboard run.

- A trained run (the shared s̄ base run, the latent-input rows) streams its metrics, episodes,
  progress and artifacts through a :class:`~server.jobs.sink.DBSink` (tee'd with the table's own
  sink) and ends ``succeeded`` with the final metrics the table uses, or ``failed`` with the error
  (``cancelled`` on Ctrl-C), keeping what it reported.
- A derived row (``gt``, further ω) evaluated from the base run's policy gets its own run too: its
  perception fit and test episodes through its sink, the base run's ``policy.pt`` (and ``gp.pt``)
  recorded as its artifacts, a ``final.json`` of its own, and a message naming the base run.

The database and artifacts folder are the server's (:class:`server.settings.Settings`:
``APRIL_DATABASE_URL``, ``APRIL_ARTIFACTS_DIR``) unless given; the schema is made or migrated by
:func:`server.store.db.init_db`, and every write is a short ``BEGIN IMMEDIATE`` transaction, so a
dashboard on the same file sees the runs appear (status, metric and episode events for SSE).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
import traceback
from pathlib import Path
from types import TracebackType
from typing import Any

from april.config import RunConfig
from april.metrics import FINAL_LEN, FINAL_SUCCESS, PHASE_EVALUATE
from april.reproduce import Row
from server.jobs.sink import DBSink
from server.lock import abandoned, acquire_run_lock, run_lock_path
from server.models import RunStatus
from server.settings import Settings
from server.store import crud
from server.store.db import init_db, make_engine, write_session

log = logging.getLogger(__name__)

EXECUTOR = crud.EXTERNAL_EXECUTOR  # "reproduce": never queued, never re-queued
SHARED_ARTIFACTS = ("policy.pt", "gp.pt")  # a derived row's, from the base run's folder
ERROR_CHARS = 8000


def group_name(table: int, quick: bool, tag: str = "") -> str:
    """The Compare group of one table's runs: ``reproduce-table2``, ``reproduce-table3-quick``,
    ``reproduce-table3-twoview`` (``april reproduce --tag twoview``)."""
    return f"reproduce-table{table}{'-' + tag if tag else ''}{'-quick' if quick else ''}"


def database_url(db: str | Path | None) -> str:
    """``--db``: a SQLite file path or a SQLAlchemy URL; None is the server's setting."""
    if db is None:
        return Settings().database_url
    text = str(db)
    return text if "://" in text else f"sqlite:///{Path(text).expanduser().resolve()}"


def stored_config(row: Row, cfg: RunConfig, quick: bool, tag: str = "") -> RunConfig:
    """The RunConfig a row's run is stored with: ``cfg`` (the one trained, for a derived row its
    own row config) with the row's RL input, a readable name and the table's group (unless
    ``cfg.group`` was set through the overrides)."""
    tree = cfg.model_dump(mode="json")
    tree.update(
        name=f"t{row.table} {row.env} {row.label}",
        group=cfg.group or group_name(row.table, quick, tag),
        input=row.input,
    )
    return RunConfig.model_validate(tree)


class StoredRun:
    """One (row, seed) run in the database; a context manager that fails the run on an exception.

    ``run_dir`` is where the row's files go; ``sink`` reports into the run. Call :meth:`finish`
    with the final metrics; leaving the ``with`` block by an exception calls :meth:`fail`.
    """

    def __init__(
        self, store: ReproduceStore, run_id: int, run_dir: Path, cfg: RunConfig, base: StoredRun | None
    ) -> None:
        self.store, self.run_id, self.run_dir, self.config, self.base = store, run_id, run_dir, cfg, base
        self.sink = DBSink(store.engine, run_id, run_dir)
        # Held while this process works on the row: a server (or the next `april reproduce`) that
        # finds the file unlocked knows the row's process is gone (:func:`fail_gone_rows`).
        self._lock = acquire_run_lock(run_dir, f"april reproduce, run {run_id}")
        self._ended = False
        if base is not None:
            for name in SHARED_ARTIFACTS:
                if (base.run_dir / name).is_file():
                    self.sink.artifact(name, base.run_dir / name)

    def __enter__(self) -> StoredRun:
        return self

    def __exit__(
        self, typ: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc is not None:
            self.fail(exc)
        elif not self._ended:
            self.fail(RuntimeError("april reproduce ended this row without a result"))

    def finish(self, final: dict[str, float]) -> None:
        """``succeeded`` with ``final`` (what the table aggregates)."""
        if self._ended:
            return
        final = {k: float(v) for k, v in final.items()}
        if self.base is not None:  # a derived row: its own final.json and last progress line
            path = self.run_dir / "final.json"
            path.write_text(
                json.dumps(
                    {
                        "final": final,
                        "policy_from_run": self.base.run_id,
                        "config": self.config.model_dump(mode="json"),
                    },
                    indent=1,
                )
            )
            self.sink.artifact("final.json", path)
            self.sink.progress(
                PHASE_EVALUATE,
                1.0,
                f"avg length {final.get(FINAL_LEN, float('nan')):.2f}, "
                f"success {final.get(FINAL_SUCCESS, float('nan')):.0%} (s̄ policy of run {self.base.run_id})",
            )
        self.sink.close()
        with write_session(self.store.engine) as session:
            crud.set_status(
                session,
                run_id=self.run_id,
                status=RunStatus.succeeded,
                final=final,
                only_from=[RunStatus.running],
            )
        self._ended = True
        self._lock.release()

    def fail(self, exc: BaseException) -> None:
        """``failed`` with the error and traceback (``cancelled`` for Ctrl-C); reports kept."""
        if self._ended:
            return
        self._ended = True
        try:
            self.sink.close()
        except Exception:
            log.exception("run %d: final flush failed", self.run_id)
        stopped = isinstance(exc, KeyboardInterrupt)
        trace = "".join(traceback.format_exception(exc))[-ERROR_CHARS:]
        error = f"{type(exc).__name__}: {exc}\n--- traceback ---\n{trace}"
        with write_session(self.store.engine) as session:
            crud.set_status(
                session,
                run_id=self.run_id,
                status=RunStatus.cancelled if stopped else RunStatus.failed,
                error="stopped by Ctrl-C (KeyboardInterrupt)" if stopped else error,
                only_from=[RunStatus.running],
            )
        self._lock.release()


def fail_gone_rows(engine: Any, artifacts_dir: Path) -> list[int]:
    """Mark ``failed`` (with the reason) the reproduce rows left ``running`` by a killed
    ``april reproduce`` (:func:`server.store.crud.fail_gone_external`); their reports are kept."""
    with write_session(engine) as session:
        ids = crud.fail_gone_external(
            session, gone=lambda run_id: abandoned(run_lock_path(Path(artifacts_dir) / str(run_id)))
        )
    if ids:
        log.warning("runs %s: their april reproduce process is gone; marked failed", ids)
    return ids


class ReproduceStore:
    """Where ``april reproduce`` records its runs: a database (made or migrated) and artifacts folder."""

    def __init__(self, db: str | Path | None = None, artifacts_dir: str | Path | None = None) -> None:
        self.database_url = database_url(db)
        self.artifacts_dir = Path(artifacts_dir) if artifacts_dir is not None else Settings().artifacts_dir
        self.engine = make_engine(self.database_url)
        init_db(self.engine)
        self.run_ids: list[int] = []
        fail_gone_rows(self.engine, self.artifacts_dir)

    def start(
        self, row: Row, cfg: RunConfig, *, quick: bool, base: StoredRun | None = None, tag: str = ""
    ) -> StoredRun:
        """A new ``running`` run for ``row`` (``base``: the run whose policy a derived row evaluates;
        ``tag``: the variant, which names the group)."""
        stored = stored_config(row, cfg, quick, tag)
        message = (
            "april reproduce"
            if base is None
            else f"april reproduce: evaluates the s̄ policy of run {base.run_id} (shared, not retrained)"
        )
        with write_session(self.engine) as session:
            run_id = crud.create_external_run(session, cfg=stored, executor=EXECUTOR, message=message,
                                              worker=f"{socket.gethostname()}:{os.getpid()}")  # fmt: skip
        self.run_ids.append(run_id)
        return StoredRun(self, run_id, self._fresh_dir(run_id), stored, base)

    def _fresh_dir(self, run_id: int) -> Path:
        """``<artifacts_dir>/<id>``; files a deleted run of the same id left there are moved aside
        (never deleted) so a resumable row does not pick up someone else's checkpoint."""
        path = Path(self.artifacts_dir) / str(run_id)
        if path.exists() and any(path.iterdir()):
            aside = path.with_name(f"{run_id}.stale-{int(time.time())}")
            log.warning("run %d: folder %s is not empty; moved to %s", run_id, path, aside)
            path.rename(aside)
        path.mkdir(parents=True, exist_ok=True)
        return path

    def close(self) -> None:
        """Release the database connections."""
        self.engine.dispose()

    def __enter__(self) -> ReproduceStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
