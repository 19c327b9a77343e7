"""The dispatcher: claims queued runs from the database and hands them to the executor.

One thread in the server process. Each tick it (1) reaps jobs that ended and settles their runs,
(2) forwards cancel requests, (3) claims queued runs (``BEGIN IMMEDIATE``, so two dispatchers never
claim the same run) while fewer than ``concurrency`` execute. At start, runs a dead server left
``running`` become ``interrupted`` and are re-queued; their worker resumes from the checkpoint in
the run folder. At stop, executing runs are stopped and left ``interrupted`` for the next start.
"""

from __future__ import annotations

import json
import logging
import threading
import time

from sqlalchemy import Engine

from server.jobs.executor import Executor, JobExit
from server.jobs.worker import EXIT_LOCKED, Job, log_tail
from server.lock import abandoned, is_locked, run_lock_path
from server.models import RunStatus
from server.settings import Settings
from server.store import crud, hash_token, make_run_token
from server.store.db import read_session, write_session

log = logging.getLogger(__name__)

GONE_SWEEP_S = 30.0  # how often rows of a killed `april reproduce` are looked for
EVENTS_KEPT = 200_000  # newest events kept for SSE replay (Last-Event-ID)


def run_resources(config: str | None, settings: Settings) -> tuple[float, float]:
    """(CPUs, GPUs) a run asks of its executor, from its config: ``resources.cpus`` / ``resources.gpus``
    when set (fractional allowed), else ``threads`` × ``APRIL_RAY_CPUS_PER_THREAD`` CPUs and
    ``APRIL_RAY_GPUS_PER_RUN`` GPUs for ``device=auto``, at least 1 for ``cuda``, none for ``cpu``."""
    try:
        cfg = json.loads(config) if config else {}
    except ValueError:
        cfg = {}
    threads = cfg.get("threads", 1) if isinstance(cfg, dict) else 1
    device = cfg.get("device", "auto") if isinstance(cfg, dict) else "auto"
    cpus = float(threads if isinstance(threads, int) and threads > 0 else 1) * settings.ray_cpus_per_thread
    gpus = {"cpu": 0.0, "cuda": max(settings.ray_gpus_per_run, 1.0)}.get(device, settings.ray_gpus_per_run)
    asked = cfg.get("resources") if isinstance(cfg, dict) else None
    if isinstance(asked, dict):
        if isinstance(asked.get("cpus"), int | float) and asked["cpus"] > 0:
            cpus = float(asked["cpus"])
        if isinstance(asked.get("gpus"), int | float) and asked["gpus"] >= 0:
            gpus = float(asked["gpus"])
    return cpus, gpus


class Dispatcher:
    """Moves runs through queued → running → (the worker or the dispatcher) a final state."""

    def __init__(self, settings: Settings, engine: Engine, executor: Executor) -> None:
        self.settings, self.engine, self.executor = settings, engine, executor
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ticks = 0
        self._last_gone_sweep = time.monotonic()
        self._orphans: set[int] = set()  # runs left running whose old worker still holds its lock

    def job(self, run_id: int, token: str | None = None, config: str | None = None) -> Job:
        """The job description of a run's attempt under these settings: the database and artifacts
        folder for a worker that writes them directly, else only the dashboard's URL and the run
        token (a Ray worker: no path, no database URL); the resources its config asks for."""
        cpus, gpus = run_resources(config, self.settings)
        common = {"run_id": run_id, "log_tail_lines": self.settings.log_tail_lines,
                  "watch_parent": self.executor.name == "local", "handle_sigterm": self.executor.name == "local",
                  "num_cpus": cpus, "num_gpus": gpus}  # fmt: skip
        if self.settings.reports_over_http():
            return Job(**common, dashboard_url=self.settings.dashboard_url(), run_token=token,
                       give_up_s=self.settings.worker_give_up_s)  # fmt: skip
        return Job(
            **common, database_url=self.settings.database_url, artifacts_dir=str(self.settings.artifacts_dir)
        )

    def worker_alive(self, run_id: int) -> bool:
        """Whether a process still holds the run's worker lock (a worker of a dead server, flushing)."""
        return is_locked(run_lock_path(self.settings.run_dir(run_id)))

    def recover(self, only: set[int] | None = None) -> list[int]:
        """Re-queue the runs a dead server left running (or interrupted) whose worker is provably gone
        (its lock free); runs whose worker still holds the lock are watched and re-queued once it is
        gone. Returns the re-queued ids."""
        if only is not None and not only:
            return []
        alive: list[int] = []
        with write_session(self.engine) as session:
            ids = crud.interrupt_orphans(session, worker_alive=self.worker_alive, only=only, alive_out=alive)
        self._orphans = (self._orphans - only if only is not None else set()) | set(alive)
        if only is None:
            self.fail_gone_reproduce_rows()
        if ids:
            log.warning("re-queued interrupted runs %s (they resume from their last checkpoint)", ids)
        if alive and only is None:
            log.warning("runs %s still have a live worker; re-queued once it exits", alive)
        return ids

    def fail_gone_reproduce_rows(self) -> list[int]:
        """Rows of an ``april reproduce`` that was killed (its rows' run locks free) become ``failed``
        with the reason, keeping what they wrote; a live one's rows hold their locks. Run at the start
        and every :data:`GONE_SWEEP_S` seconds."""
        self._last_gone_sweep = time.monotonic()
        with write_session(self.engine) as session:
            ids = crud.fail_gone_external(
                session, gone=lambda run_id: abandoned(run_lock_path(self.settings.run_dir(run_id)))
            )
        if ids:
            log.warning("runs %s: their april reproduce process is gone; marked failed", ids)
        return ids

    def start(self) -> None:
        """Recover orphans, then tick in a background thread."""
        self.recover()
        self._thread = threading.Thread(target=self._loop, name="april-dispatcher", daemon=True)
        self._thread.start()

    def wake(self) -> None:
        """Tick now (a run was queued or a cancel requested)."""
        self._wake.set()

    def stop(self) -> None:
        """Stop ticking; stop executing runs and leave them ``interrupted``."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=30)
        ids = self.executor.shutdown(self.settings.cancel_grace_s)
        with write_session(self.engine) as session:
            for run_id in ids:
                crud.set_status(
                    session,
                    run_id=run_id,
                    status=RunStatus.interrupted,
                    error="server stopped while the run executed; it resumes at the next start",
                    only_from=[RunStatus.running],
                )
        for exit_ in self.executor.poll():
            self._settle(exit_)

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self.tick()
            except Exception:
                log.exception("dispatcher tick failed")
            self._wake.wait(self.settings.poll_s)
            self._wake.clear()

    def tick(self) -> None:
        """One pass: reap, forward cancels, re-queue orphans whose worker is gone, claim."""
        for exit_ in self.executor.poll():
            self._settle(exit_)
        if self._orphans:
            self.recover(only=self._orphans - self.executor.active())
        if time.monotonic() - self._last_gone_sweep >= GONE_SWEEP_S:
            self.fail_gone_reproduce_rows()
        active = self.executor.active()
        if active:
            with read_session(self.engine) as session:
                flagged = crud.cancel_flagged(session, run_ids=active)
            for run_id in flagged:
                self.executor.cancel(int(run_id), self.settings.cancel_grace_s)
        while not self._stop.is_set() and len(self.executor.active()) < self.settings.concurrency:
            token: str | None = None
            config: str | None = None
            with write_session(self.engine) as session:
                run = crud.claim_next_run(session, executor=self.executor.name)
                run_id = run.id if run else None
                if run is not None:  # the attempt's run token: only its hash is stored
                    token = make_run_token(int(run.id or 0), run.attempts)
                    crud.set_run_token(session, run=run, token_hash=hash_token(token))
                    config = run.config
            if run_id is None:
                break
            try:
                worker = self.executor.submit(self.job(run_id, token, config))
            except Exception as e:
                log.exception("run %d: could not start", run_id)
                with write_session(self.engine) as session:
                    crud.set_status(
                        session,
                        run_id=run_id,
                        status=RunStatus.failed,
                        error=f"could not start a worker: {e}",
                    )
                continue
            with write_session(self.engine) as session:
                crud.set_worker(session, run_id=run_id, worker=worker)
        self._ticks += 1
        if self._ticks % 400 == 0:
            with write_session(self.engine) as session:
                crud.prune_events(session, keep=EVENTS_KEPT)

    def _settle(self, exit_: JobExit) -> None:
        """Decide the state of a run whose job ended without writing its own outcome."""
        with write_session(self.engine) as session:
            run = crud.get_run(session, run_id=exit_.run_id)
            if run is None or run.status != RunStatus.running:
                return  # the worker wrote succeeded/failed itself, or the run was deleted
            if exit_.exit_code == EXIT_LOCKED:  # another worker still executes it: watch, re-queue when gone
                log.warning(
                    "run %d: an earlier worker still holds it; re-queued once that exits", exit_.run_id
                )
                self._orphans.add(exit_.run_id)
                return
            if run.cancel_requested:
                crud.set_status(
                    session, run_id=run.id or 0, status=RunStatus.cancelled, error="cancelled by request"
                )
                log.info("run %d cancelled", exit_.run_id)
                return
            if self._stop.is_set():
                crud.set_status(
                    session,
                    run_id=run.id or 0,
                    status=RunStatus.interrupted,
                    error="server stopped while the run executed",
                )
                return
            tail = log_tail(self.settings.run_dir(exit_.run_id) / "run.log", self.settings.log_tail_lines)
            crud.set_status(
                session,
                run_id=run.id or 0,
                status=RunStatus.failed,
                error=f"{exit_.reason}\n--- log tail ---\n{tail}",
            )
            log.warning("run %d failed: %s", exit_.run_id, exit_.reason)
