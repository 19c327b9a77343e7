"""The executor named by ``APRIL_EXECUTOR`` (kept apart from :mod:`server.jobs.executor`, which the
executors import, so that no import circle joins them)."""

from __future__ import annotations

from server.jobs.executor import Executor
from server.jobs.local import LocalExecutor
from server.jobs.ray_executor import RayExecutor


def make_executor(name: str, *, ray_address: str | None = None, worker_nice: int = 0) -> Executor:
    """The executor named by ``APRIL_EXECUTOR`` (``worker_nice``: ``APRIL_WORKER_NICE``, local only)."""
    if name == "local":
        return LocalExecutor(nice=worker_nice)
    if name == "ray":
        return RayExecutor(address=ray_address)
    raise ValueError(f"APRIL_EXECUTOR={name!r}: unknown executor; use 'local' or 'ray'")
