"""The executor interface: where a claimed run actually executes.

The dispatcher only ever calls these five methods, so an executor is anything that can start a
:class:`~server.jobs.worker.Job`, say which jobs ended and how, stop one, and stop all.
``local`` (:mod:`server.jobs.local`) spawns processes; ``ray`` (:mod:`server.jobs.ray_executor`)
submits Ray tasks. Both run :func:`server.jobs.worker.run_job`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from server.jobs.worker import Job


@dataclass(frozen=True)
class JobExit:
    """A job that ended: its run, the exit code (None if unknown) and a one-line reason."""

    run_id: int
    exit_code: int | None
    reason: str


@runtime_checkable
class Executor(Protocol):
    """Runs jobs somewhere; polled by the dispatcher from one thread."""

    name: str

    def submit(self, job: Job) -> str:
        """Start a job; return a worker id for the run row (a pid, a task id)."""
        ...

    def poll(self) -> list[JobExit]:
        """Jobs that ended since the last poll."""
        ...

    def cancel(self, run_id: int, grace_s: float) -> None:
        """Ask a job to stop (SIGTERM or equivalent), forcing it after ``grace_s`` seconds."""
        ...

    def active(self) -> set[int]:
        """Run ids of the jobs still executing."""
        ...

    def shutdown(self, grace_s: float) -> list[int]:
        """Stop every job (the server is going away); return their run ids."""
        ...
