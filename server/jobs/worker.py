"""The job itself, run in a worker process: load the run's config, call the core, report to SQLite.

:func:`run_job` is what every executor runs (a spawned process for ``local``, a task for ``ray``):
``april.pipeline.run(cfg, DBSink(...), run_dir, resume=True)``. It writes the run's own outcome
(``succeeded`` with the final metrics, or ``failed`` with the exception and the log tail). Killed
from outside (cancel, SIGKILL, a dying server) it writes nothing more; the dispatcher decides.

Everything the process prints, C-level crashes included, goes to ``<run_dir>/run.log``.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

log = logging.getLogger(__name__)

EXIT_CANCELLED = 143  # 128 + SIGTERM, as a shell would report it
EXIT_LOCKED = 75  # EX_TEMPFAIL: another worker still holds the run's lock
RUN_LOCK_WAIT_S = 15.0  # a worker whose server died flushes and exits within about a second


@dataclass(frozen=True)
class Job:
    """What a worker needs to run one run: the run id and where the database and artifacts are."""

    run_id: int
    database_url: str
    artifacts_dir: str
    log_tail_lines: int = 40
    watch_parent: bool = True  # exit when the server process that spawned us is gone
    handle_sigterm: bool = True  # SIGTERM stops the run cleanly (off inside a Ray worker)

    @property
    def run_dir(self) -> Path:
        return Path(self.artifacts_dir) / str(self.run_id)

    @property
    def log_path(self) -> Path:
        return self.run_dir / "run.log"


class Stopped(BaseException):
    """Raised in the worker's main thread by SIGTERM: stop now, flush what was reported."""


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
    reported before that checkpoint must already be in the database."""
    while True:
        time.sleep(1.0)
        if os.getppid() != ppid:
            logging.getLogger(__name__).error("server process %d is gone; flushing and exiting", ppid)
            try:
                for sink in _ACTIVE_SINK:
                    sink.close()
            finally:
                os._exit(EXIT_CANCELLED)


def _on_sigterm(_signum: int, _frame: Any) -> None:
    raise Stopped("stopped by SIGTERM (cancel or server shutdown)")


def run_job(job: Job) -> int:
    """Run one run to its end; return the process exit code (0 done, 1 failed, 143 stopped)."""
    with _logs_to(job.log_path):
        if job.watch_parent:
            threading.Thread(target=_watch_parent, args=(os.getppid(),), daemon=True).start()
        if job.handle_sigterm and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGTERM, _on_sigterm)
        return _run(job)


def _run(job: Job) -> int:
    """Hold the run's worker lock, then :func:`_execute`; a failure before the core starts (a config
    that no longer validates, a corrupt checkpoint, a database that cannot be opened) is written to
    ``run.log`` and to the run's error like one inside the core."""
    from server.lock import LockHeld, acquire_run_lock

    try:
        # A worker of an earlier attempt may still be flushing (its server was killed): wait for it,
        # so the two never write at once and the resume below sees everything it reported.
        lock = acquire_run_lock(job.run_dir, f"worker of run {job.run_id}", wait_s=RUN_LOCK_WAIT_S)
    except LockHeld as e:
        log.error("run %d not started: %s", job.run_id, e)
        return EXIT_LOCKED  # the run is someone else's: its state is left to that worker
    try:
        return _execute(job)
    except BaseException as e:  # noqa: BLE001 - reported below, then the process ends
        log.error("run %d could not start:\n%s", job.run_id, traceback.format_exc())
        _report_failure(job, f"could not start: {type(e).__name__}: {e}")
        return 1
    finally:
        lock.release()


def _report_failure(job: Job, reason: str) -> None:
    """Mark the run failed with ``reason`` and the log tail (best effort: the database may be why)."""
    from server import crud
    from server.db import make_engine, write_session
    from server.models import RunStatus

    for h in logging.getLogger().handlers:
        h.flush()
    error = f"{reason}\n--- log tail ---\n{log_tail(job.log_path, job.log_tail_lines)}"
    try:
        engine = make_engine(job.database_url)
        try:
            with write_session(engine) as session:
                crud.set_status(session, run_id=job.run_id, status=RunStatus.failed, error=error,
                                only_from=[RunStatus.running])  # fmt: skip
        finally:
            engine.dispose()
    except Exception:
        log.exception("run %d: could not record the failure", job.run_id)


def _execute(job: Job) -> int:
    from april.config import RunConfig, format_validation_error
    from server import crud
    from server.db import make_engine, read_session

    engine = make_engine(job.database_url)
    try:
        with read_session(engine) as session:
            run = crud.get_run(session, run_id=job.run_id)
            if run is None:
                log.error("run %d does not exist", job.run_id)
                return 1
            try:
                cfg = RunConfig.model_validate_json(run.config)
            except ValidationError as e:
                raise ValueError(f"the stored config no longer validates:\n{format_validation_error(e)}") from None
        log.info("run %d (%s) starting, attempt %d, pid %d", job.run_id, cfg.name, run.attempts, os.getpid())
        after = _forget_after_checkpoint(engine, job, cfg) if run.attempts > 1 else None
        return _core(job, engine, cfg, after)
    finally:
        engine.dispose()


def _core(job: Job, engine: Any, cfg: Any, resumed_after: int | None) -> int:
    from server import crud
    from server.db import write_session
    from server.jobs.sink import DBSink
    from server.models import RunStatus

    sink = DBSink(engine, job.run_id, job.run_dir, replace_upto=resumed_after)
    _ACTIVE_SINK.append(sink)
    try:
        from april.pipeline import run as pipeline_run

        final = pipeline_run(cfg, sink, job.run_dir, resume=True)
        sink.close()
        with write_session(engine) as session:
            crud.set_status(
                session,
                run_id=job.run_id,
                status=RunStatus.succeeded,
                final={k: float(v) for k, v in (final or {}).items()},
                only_from=[RunStatus.running],
            )
        log.info("run %d succeeded: %s", job.run_id, final)
        return 0
    except (Stopped, KeyboardInterrupt) as e:  # SIGTERM here, ray.cancel in a Ray worker
        log.warning("run %d: %s", job.run_id, e or type(e).__name__)
        sink.close()
        log.info("run %d: reports flushed; worker exits", job.run_id)
        return EXIT_CANCELLED
    except BaseException as e:  # noqa: BLE001 - every failure is reported, then the process ends
        log.error("run %d failed:\n%s", job.run_id, traceback.format_exc())
        try:
            sink.close()
        except Exception:
            log.exception("run %d: final flush failed", job.run_id)
        for h in logging.getLogger().handlers:
            h.flush()
        error = f"{type(e).__name__}: {e}\n--- log tail ---\n{log_tail(job.log_path, job.log_tail_lines)}"
        with write_session(engine) as session:
            crud.set_status(
                session,
                run_id=job.run_id,
                status=RunStatus.failed,
                error=error,
                only_from=[RunStatus.running],
            )
        return 1
    finally:
        _ACTIVE_SINK.clear()


def _forget_after_checkpoint(engine: Any, job: Job, cfg: Any) -> int:
    """Before a resumed attempt: drop what the core will report again (metrics past the checkpoint's
    iteration, the final test episodes), so the database mirrors the run folder's checkpoint; the
    event log is cut the same way (metric points past it taken out of their events, episode events
    removed), and a ``status`` event with ``resumed_after_step`` tells live clients to do the same."""
    from april.pipeline import load_checkpoint
    from server.db import write_session

    ckpt = load_checkpoint(job.run_dir, cfg)
    after = int(ckpt["iteration"]) if ckpt else -1
    with write_session(engine) as session:
        dropped = forget_after(session, run_id=job.run_id, after=after)
    log.info("run %d resumes after iteration %d (%d later metric points and the test episodes dropped)",
             job.run_id, after, dropped)  # fmt: skip
    return after


def forget_after(session: Any, *, run_id: int, after: int) -> int:
    """In the caller's write transaction: delete a run's metric rows with step > ``after`` and its
    episodes, and make the event log agree; return how many metric rows went."""
    import json

    from sqlalchemy import text

    from server import crud

    conn = session.connection()
    gone = conn.execute(text("DELETE FROM metric WHERE run_id = :r AND step > :s"), {"r": run_id, "s": after})
    conn.execute(text("DELETE FROM episode WHERE run_id = :r"), {"r": run_id})
    conn.execute(text("DELETE FROM event WHERE run_id = :r AND kind = 'episode'"), {"r": run_id})
    stale = conn.execute(
        text(
            "SELECT id, data FROM event WHERE run_id = :r AND kind = 'metrics' AND EXISTS "
            "(SELECT 1 FROM json_each(event.data, '$.points') WHERE json_extract(value, '$[1]') > :s)"
        ),
        {"r": run_id, "s": after},
    ).fetchall()
    for event_id, raw in stale:
        data = json.loads(raw)
        data["points"] = [p for p in data.get("points", []) if int(p[1]) <= after]
        if data["points"]:
            conn.execute(text("UPDATE event SET data = :d WHERE id = :i"), {"d": json.dumps(data), "i": event_id})
        else:
            conn.execute(text("DELETE FROM event WHERE id = :i"), {"i": event_id})
    crud.add_event(session, run_id=run_id, kind="status",
                   data={"run_id": run_id, "status": "running", "resumed_after_step": after})  # fmt: skip
    return int(gone.rowcount or 0)


def main(job: Job) -> None:
    """Entry point of a spawned worker process."""
    code = run_job(job)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
