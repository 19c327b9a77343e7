"""The ``local`` executor: one spawned process per run (``multiprocessing`` 'spawn', never fork,
because torch and MuJoCo's EGL context do not survive a fork).

Workers run ``APRIL_WORKER_NICE`` (default 10) nicer than the server: on a machine with as many
runs as cores, a worker at the server's own priority took half the CPU the dashboard needed to
answer its clients (issue 23). The executor renices the child as soon as it exists (its imports
included), and the worker sets the same niceness on itself first thing (:func:`server.jobs.worker.
lower_priority`), before any thread of its own starts: threads inherit it.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import os
import signal
import time
from dataclasses import dataclass, field
from multiprocessing.process import BaseProcess

from server.jobs.executor import JobExit
from server.jobs.worker import Job, lower_priority, main

log = logging.getLogger(__name__)


def describe_exit(code: int | None) -> str:
    """`exited with code 1`, `killed by signal 9 (SIGKILL)`."""
    if code is None:
        return "ended with an unknown status"
    if code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = "?"
        return f"killed by signal {-code} ({name})"
    return f"exited with code {code}"


@dataclass
class _Proc:
    job: Job
    process: BaseProcess
    kill_at: float | None = None  # monotonic deadline for SIGKILL after a SIGTERM
    started: float = field(default_factory=time.monotonic)


class LocalExecutor:
    """Spawned worker processes on this machine; concurrency is bounded by the dispatcher."""

    name = "local"

    def __init__(self, nice: int = 0) -> None:
        self._ctx = mp.get_context("spawn")
        self._procs: dict[int, _Proc] = {}
        self.nice = nice  # how much nicer than this process its workers run (APRIL_WORKER_NICE)

    def worker_niceness(self) -> int:
        """The niceness a worker gets: this process's own plus :attr:`nice`, at most 19."""
        return min(19, os.getpriority(os.PRIO_PROCESS, 0) + self.nice)

    def submit(self, job: Job) -> str:
        if self.nice:
            job = dataclasses.replace(job, nice=self.worker_niceness())
        process = self._ctx.Process(target=main, args=(job,), name=f"april-run-{job.run_id}", daemon=False)
        process.start()
        if job.nice is not None and process.pid is not None:
            lower_priority(job.nice, pid=process.pid)  # now, so that its imports already run niced
        self._procs[job.run_id] = _Proc(job, process)
        log.info("run %d: spawned worker pid %d (niceness %s)", job.run_id, process.pid,
                 job.nice if job.nice is not None else "as the server's")  # fmt: skip
        return str(process.pid)

    def pid(self, run_id: int) -> int | None:
        """The worker pid of a run (None when it is not executing here)."""
        p = self._procs.get(run_id)
        return p.process.pid if p else None

    def poll(self) -> list[JobExit]:
        ended: list[JobExit] = []
        now = time.monotonic()
        for run_id, p in list(self._procs.items()):
            if p.process.is_alive():
                if p.kill_at is not None and now >= p.kill_at:
                    log.warning("run %d: worker ignored SIGTERM; sending SIGKILL", run_id)
                    p.process.kill()
                    p.kill_at = None
                continue
            p.process.join(timeout=0)
            code = p.process.exitcode
            ended.append(JobExit(run_id, code, f"worker process {p.process.pid} {describe_exit(code)}"))
            p.process.close()
            del self._procs[run_id]
        return ended

    def cancel(self, run_id: int, grace_s: float) -> None:
        p = self._procs.get(run_id)
        if p is None or not p.process.is_alive() or p.kill_at is not None:
            return
        p.process.terminate()
        p.kill_at = time.monotonic() + grace_s

    def active(self) -> set[int]:
        return set(self._procs)

    def shutdown(self, grace_s: float) -> list[int]:
        ids = list(self._procs)
        for run_id in ids:
            self.cancel(run_id, grace_s)
        deadline = time.monotonic() + grace_s
        for p in self._procs.values():
            p.process.join(timeout=max(deadline - time.monotonic(), 0.0))
            if p.process.is_alive():
                p.process.kill()
                p.process.join(timeout=5)
        self._procs.clear()
        return ids
