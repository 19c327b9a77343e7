"""The job itself, run in a worker process: load the run's config, call the core, report to its store.

:func:`run_job` is what every executor runs (a spawned process for ``local``, a task for ``ray``):
``april.pipeline.run(cfg, StoreSink(store), run_dir, resume=True)`` where ``store`` is a
:class:`~server.store.RunStore`: the dashboard's SQLite file for a local worker, its ingestion API
(URL + run token, no path) for a worker anywhere. It writes the run's own outcome (``succeeded``
with the final metrics, or ``failed`` with the exception and the log tail). Killed from outside
(cancel, SIGKILL, a dying server) it writes nothing more; the dispatcher decides.

Everything the process prints, C-level crashes included, goes to ``<run_dir>/run.log``.
"""

from __future__ import annotations

import errno
import logging
import multiprocessing
import os
import select
import shutil
import signal
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from april.config import RunConfig, format_validation_error
from server.auth import install_log_redaction
from server.jobs.http_store import HTTPStore
from server.jobs.sink import RunStopped, StoreSink
from server.lock import LockHeld, acquire_run_lock
from server.store import SQLStore, parse_run_token
from server.store.db import make_engine

log = logging.getLogger(__name__)

EXIT_CANCELLED = 143  # 128 + SIGTERM, as a shell would report it
EXIT_LOCKED = 75  # EX_TEMPFAIL: another worker still holds the run's lock
RUN_LOCK_WAIT_S = 15.0  # a worker whose server died flushes and exits within about a second


@dataclass(frozen=True)
class Job:
    """What a worker needs to run one run, and nothing more.

    A local worker (``direct``) gets the dashboard's database URL and artifacts folder and writes
    them itself. A worker anywhere (``remote``: every Ray worker) gets only the dashboard's URL and
    the attempt's run token; its run folder is a scratch folder of its own machine
    (``$APRIL_WORKER_DIR`` or the temp dir), filled from the dashboard for a resume and mirrored
    back to it. ``num_cpus``/``num_gpus`` are the resources an executor reserves for it."""

    run_id: int
    database_url: str | None = None
    artifacts_dir: str | None = None
    dashboard_url: str | None = None
    run_token: str | None = field(default=None, repr=False)  # never logged
    log_tail_lines: int = 40
    watch_parent: bool = True  # exit when the server process that spawned us is gone
    handle_sigterm: bool = True  # SIGTERM stops the run cleanly (off inside a Ray worker)
    give_up_s: float = 60.0  # a remote worker fails its run after the dashboard was away this long
    num_cpus: float = 1.0
    num_gpus: float = 0.0
    nice: int | None = None  # the niceness it sets itself to first (local: APRIL_WORKER_NICE); None: kept

    @property
    def remote(self) -> bool:
        return self.dashboard_url is not None

    @property
    def attempt(self) -> int:
        """The attempt a remote job's token was issued for (0 for a direct job)."""
        parsed = parse_run_token(self.run_token or "")
        return parsed[1] if parsed else 0

    @property
    def run_dir(self) -> Path:
        if self.remote:
            base = Path(os.environ.get("APRIL_WORKER_DIR") or Path(tempfile.gettempdir()) / "april-worker")
            return base / f"run-{self.run_id}-attempt-{self.attempt}"
        return Path(self.artifacts_dir or ".") / str(self.run_id)

    @property
    def log_path(self) -> Path:
        return self.run_dir / "run.log"

    def open_store(self) -> Any:
        """The :class:`~server.store.RunStore` this job reports to."""
        if self.remote:
            assert self.dashboard_url is not None and self.run_token is not None
            return HTTPStore(
                self.dashboard_url, self.run_id, self.run_token, self.run_dir, give_up_s=self.give_up_s
            )
        if not self.database_url:
            raise ValueError(f"job of run {self.run_id} names neither a database nor a dashboard URL")
        return SQLStore(make_engine(self.database_url), self.run_id, self.run_dir, owns_engine=True)


Stopped = RunStopped  # SIGTERM in the worker's main thread, or a cancel the store reported


def log_tail(path: Path, lines: int = 40) -> str:
    """The last ``lines`` lines of a log file ('' if it does not exist)."""
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(f.tell() - 256 * lines, 0))
            text = f.read().decode("utf-8", errors="replace")
    except OSError:
        return ""
    return "\n".join(text.splitlines()[-lines:])


@contextmanager
def _logs_to(path: Path) -> Iterator[None]:
    """Send fds 1 and 2 (Python and C output alike) and the root logger to ``path``; restore after."""
    path.parent.mkdir(parents=True, exist_ok=True)
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    root = logging.getLogger()
    old_level = root.level
    root.addHandler(handler)
    root.setLevel(logging.INFO)
    try:
        yield
    finally:
        root.removeHandler(handler)
        root.setLevel(old_level)
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        os.close(saved[0])
        os.close(saved[1])


_ACTIVE_SINK: list[Any] = []  # the running job's sink, flushed by the watchdog before it exits


def _watch_parent(ppid: int) -> None:
    """Exit when the spawning server dies (so a restarted server never sees two workers), after
    writing what the sink still holds: the run resumes from its checkpoint, and every metric
    reported before that checkpoint must already be in the database.

    Woken at once by the spawn pipe (``multiprocessing.parent_process().sentinel`` reads EOF when the
    server's end closes: its death, kill -9 included), confirmed by the parent pid; where the pipe
    closed while the server lives (its process object gone) or there is none, the parent pid is
    polled every 50 ms. (It polled every second: 2.25 s from a server's kill -9 to its worker's exit.)"""
    parent = multiprocessing.parent_process()
    sentinel = parent.sentinel if parent is not None else None
    while True:
        if sentinel is not None:
            try:
                readable, _, _ = select.select([sentinel], [], [], 1.0)
            except (OSError, ValueError):
                readable, sentinel = [], None
            if readable and os.getppid() == ppid:
                time.sleep(0.05)  # the server's exit closes the pipe just before the worker is reparented
                if os.getppid() == ppid:
                    sentinel = None  # closed while the server lives: poll instead
        else:
            time.sleep(0.05)
        if os.getppid() != ppid:
            logger = logging.getLogger(__name__)
            logger.error("server process %d is gone; flushing and exiting", ppid)
            t = time.monotonic()
            try:
                for sink in _ACTIVE_SINK:
                    sink.close()
            finally:
                logger.error("flushed in %.2f s; exiting", time.monotonic() - t)
                os._exit(EXIT_CANCELLED)


def _on_sigterm(_signum: int, _frame: Any) -> None:
    raise RunStopped("stopped by SIGTERM (cancel or server shutdown)")


def lower_priority(niceness: int, pid: int = 0) -> None:
    """Make a process (``pid``; 0: this one, i.e. its calling thread) at least this nice. Threads it
    starts afterwards inherit it. Never raises: a niceness cannot be lowered without privileges,
    and a process that is already gone needs none."""
    try:
        if os.getpriority(os.PRIO_PROCESS, pid) < niceness:
            os.setpriority(os.PRIO_PROCESS, pid, niceness)
    except OSError as e:
        log.warning("could not set the niceness of process %s to %d: %s", pid or os.getpid(), niceness, e)


def run_job(job: Job) -> int:
    """Run one run to its end; return the process exit code (0 done, 1 failed, 143 stopped)."""
    if job.nice is not None:  # before any thread of this worker starts (the watcher, torch's)
        lower_priority(job.nice)
    # run.log is served to users: neither the run token nor the user token may reach it
    install_log_redaction([job.run_token or "", os.environ.get("APRIL_TOKEN", "")])
    if job.remote:  # a fresh scratch folder: the dashboard's copy is the run's truth
        shutil.rmtree(job.run_dir, ignore_errors=True)
        job.run_dir.mkdir(parents=True, exist_ok=True)
    try:
        with _logs_to(job.log_path):
            if job.watch_parent:
                threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
            if job.handle_sigterm and threading.current_thread() is threading.main_thread():
                signal.signal(signal.SIGTERM, _on_sigterm)
            return _run(job)
    finally:
        if job.remote:
            shutil.rmtree(job.run_dir, ignore_errors=True)


def _run(job: Job) -> int:
    """Hold the run's worker lock, then :func:`_execute`; a failure before the core starts (a config
    that no longer validates, a corrupt checkpoint, a database or dashboard that cannot be reached)
    is written to ``run.log`` and to the run's error like one inside the core."""
    try:
        # A worker of an earlier attempt may still be flushing (its server was killed): wait for it,
        # so the two never write at once and the resume below sees everything it reported. (A remote
        # worker's folder is its own; the dashboard fences earlier attempts by their tokens.)
        lock = acquire_run_lock(job.run_dir, f"worker of run {job.run_id}", wait_s=RUN_LOCK_WAIT_S)
    except LockHeld as e:
        log.error("run %d not started: %s", job.run_id, e)
        return EXIT_LOCKED  # the run is someone else's: its state is left to that worker
    store = None
    try:
        store = job.open_store()
        return _execute(job, store)
    except BaseException as e:  # noqa: BLE001 - reported below, then the process ends
        if isinstance(e, CheckpointUnreadable):  # the message says it all
            log.error("run %d could not start: %s", job.run_id, e)
        else:
            log.error("run %d could not start:\n%s", job.run_id, traceback.format_exc())
        _report_failure(job, store, f"{_disk_full(job.run_dir, e)}could not start: {type(e).__name__}: {e}")
        return 1
    finally:
        if store is not None:
            store.close()
        lock.release()


def _report_failure(job: Job, store: Any, reason: str) -> None:
    """Mark the run failed with ``reason`` and the log tail (best effort: the store may be why)."""
    for h in logging.getLogger().handlers:
        h.flush()
    error = f"{reason}\n--- log tail ---\n{log_tail(job.log_path, job.log_tail_lines)}"
    try:
        (store or job.open_store()).finish(error=error)
    except BaseException:  # noqa: BLE001
        log.exception("run %d: could not record the failure", job.run_id)


def _execute(job: Job, store: Any) -> int:
    start = store.start()
    if job.remote and start.attempt > 1:
        names = store.fetch_files(job.run_dir)
        log.info("run %d: fetched %d files of the run folder from %s: %s", job.run_id, len(names),
                 job.dashboard_url, ", ".join(names))  # fmt: skip
    try:
        cfg = RunConfig.model_validate(start.config)
    except ValidationError as e:
        raise ValueError(f"the stored config no longer validates:\n{format_validation_error(e)}") from None
    where = f"reports to {job.dashboard_url}" if job.remote else "writes the database"
    log.info(
        "run %d (%s) starting, attempt %d, pid %d, %s",
        job.run_id,
        cfg.name,
        start.attempt,
        os.getpid(),
        where,
    )
    after = _forget_after_checkpoint(store, job, cfg) if start.attempt > 1 else None
    return _core(job, store, cfg, after)


def _core(job: Job, store: Any, cfg: Any, replace_upto: int | None) -> int:
    sink = StoreSink(store, job.run_dir, replace_upto=replace_upto, stop_on_cancel=job.remote)
    _ACTIVE_SINK.append(sink)
    try:
        # Lazy on purpose (also in _forget_after_checkpoint): the server process imports this module
        # through its executors and never loads torch, MuJoCo or gpytorch; the worker process does here.
        from april.pipeline import run as pipeline_run

        final = pipeline_run(cfg, sink, job.run_dir, resume=True)
        sink.close()
        log.info("run %d reported %d metric points, %d episodes, %d artifacts", job.run_id,
                 sink.points_written, sink.episodes_written, len(sink.artifact_names))  # fmt: skip
        store.finish(final={k: float(v) for k, v in (final or {}).items()})
        log.info("run %d succeeded: %s", job.run_id, final)
        return 0
    except (RunStopped, KeyboardInterrupt) as e:  # SIGTERM here, ray.cancel in a Ray worker, a cancel
        log.warning("run %d: %s", job.run_id, e or type(e).__name__)
        try:
            sink.close()
            if job.remote:
                store.sync_log()
        except Exception:
            log.exception("run %d: final flush failed", job.run_id)
        log.info("run %d: reports flushed; worker exits", job.run_id)
        return EXIT_CANCELLED
    except BaseException as e:  # noqa: BLE001 - every failure is reported, then the process ends
        log.error("run %d failed:\n%s", job.run_id, traceback.format_exc())
        try:
            sink.close()
        except BaseException:  # noqa: BLE001
            log.exception("run %d: final flush failed", job.run_id)
        for h in logging.getLogger().handlers:
            h.flush()
        error = (f"{_disk_full(job.run_dir, e)}{type(e).__name__}: {e}\n--- log tail ---\n"
                 f"{log_tail(job.log_path, job.log_tail_lines)}")  # fmt: skip
        try:
            store.finish(error=error)
        except BaseException:  # noqa: BLE001
            log.exception("run %d: could not record the failure", job.run_id)
        return 1
    finally:
        _ACTIVE_SINK.clear()


LOW_DISK_BYTES = 64 << 20


def _disk_full(run_dir: Path, e: BaseException) -> str:
    """A first line for a run's error when its disk is full: the failure names ENOSPC somewhere in its
    chain, or the run folder's file system has under :data:`LOW_DISK_BYTES` free (``torch.save``
    says only "file write failed"); else ''."""
    chain, seen = [], set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        chain.append(e)
        e = e.__cause__ or e.__context__  # type: ignore[assignment]  # BaseException | None into the loop's Exception | None
    enospc = any(isinstance(x, OSError) and x.errno == errno.ENOSPC for x in chain)
    try:
        free: int | None = shutil.disk_usage(run_dir).free
    except OSError:
        free = None
    if not enospc and (free is None or free >= LOW_DISK_BYTES):
        return ""
    left = f"{free} bytes free" if free is not None else "no space left"
    return (
        f"disk full: the file system holding {run_dir} has {left}; free space and retry (the run "
        "resumes from its last complete checkpoint).\n"
    )


class CheckpointUnreadable(ValueError):
    """A resumed attempt met a checkpoint it cannot load (the message says which and what to do)."""


def _forget_after_checkpoint(store: Any, job: Job, cfg: Any) -> int:
    """Before a resumed attempt: drop what the core will report again (metrics past the checkpoint's
    iteration, the final test episodes), so the store mirrors the run folder's checkpoint (the
    dashboard's copy, for a remote worker), keeping the rows of the fits it reuses
    (:func:`april.pipeline.resume_keeps`); see :func:`server.store.crud.forget_after`. Return the last
    step a point the attempt reports again replaces (a redone fit's, a redone evaluation's)."""
    from april.pipeline import CHECKPOINT, load_checkpoint, resume_keeps  # lazy on purpose: torch (see _core)

    path = job.run_dir / CHECKPOINT
    try:
        ckpt = load_checkpoint(job.run_dir, cfg)
    except Exception as e:  # truncated or corrupt: say so, and change nothing the run has stored
        size = path.stat().st_size if path.exists() else 0
        raise CheckpointUnreadable(
            f"the run's checkpoint {CHECKPOINT} ({size} bytes) cannot be read, so this attempt cannot resume "
            f"from it ({type(e).__name__}: {str(e)[:300]}); it is truncated or corrupt. Nothing stored was "
            f"changed. Delete {path} and retry to start the run over."
        ) from None
    after = int(ckpt["iteration"]) if ckpt else -1
    keep = resume_keeps(cfg, after)
    dropped = store.resume(after, keep)
    log.info("run %d resumes after iteration %d (%d later metric points and the test episodes dropped; "
             "the fits' rows up to step %d kept)", job.run_id, after, dropped, keep)  # fmt: skip
    return max(after, keep)


def main(job: Job) -> None:
    """Entry point of a spawned worker process."""
    code = run_job(job)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
