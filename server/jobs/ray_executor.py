"""The ``ray`` executor: each run is a Ray task (``ray.remote``) running :func:`run_job`.

``APRIL_RAY_ADDRESS`` names an existing cluster (``host:6379``, ``ray://…`` or ``auto``); without it
``ray.init()`` starts a local one. A task's job carries the dashboard's URL (``APRIL_PUBLIC_URL``)
and the attempt's run token, no database URL and no path: the worker reports over the ingestion API
from any machine, into a scratch folder of its own (:class:`~server.jobs.http_store.HTTPStore`).
Each task reserves the CPUs and GPUs its run's config asks for (``Job.num_cpus``/``num_gpus``,
fractional allowed; :func:`server.jobs.dispatcher.run_resources`). Cancel reaches the worker two
ways: the dashboard's reply to its next batch (it stops at the core's next report) and
``ray.cancel`` (a KeyboardInterrupt in the task); forced after the grace period.
"""

from __future__ import annotations

import logging
import time
from typing import Any

from server.jobs.executor import JobExit
from server.jobs.worker import Job, run_job

log = logging.getLogger(__name__)


def _ray_job(job: Job) -> int:
    """The task body: the same job a local worker runs, in a Ray worker process."""
    return run_job(job)


class RayExecutor:
    """Runs jobs as Ray tasks with one CPU each; the dispatcher bounds how many at once."""

    name = "ray"

    def __init__(
        self, address: str | None = None, num_cpus: float = 1.0, init_kwargs: dict[str, Any] | None = None
    ) -> None:
        import ray

        self._ray = ray
        if not ray.is_initialized():
            ray.init(address=address, include_dashboard=False, log_to_driver=False, **(init_kwargs or {}))
        self._remote = ray.remote(num_cpus=num_cpus, max_retries=0)(_ray_job)
        self._refs: dict[int, Any] = {}
        self._force_at: dict[int, float] = {}

    def submit(self, job: Job) -> str:
        if job.database_url or job.artifacts_dir or not job.dashboard_url:
            raise ValueError(
                f"run {job.run_id}: a Ray job reports over HTTP (dashboard URL + run token only)"
            )
        ref = self._remote.options(num_cpus=job.num_cpus, num_gpus=job.num_gpus).remote(job)
        self._refs[job.run_id] = ref
        return f"ray:{ref.task_id().hex()}"

    def poll(self) -> list[JobExit]:
        if not self._refs:
            return []
        ready, _ = self._ray.wait(list(self._refs.values()), num_returns=len(self._refs), timeout=0)
        done = {id(r) for r in ready}
        ended: list[JobExit] = []
        now = time.monotonic()
        for run_id, ref in list(self._refs.items()):
            if id(ref) not in done:
                if run_id in self._force_at and now >= self._force_at[run_id]:
                    log.warning("run %d: Ray task ignored cancel; forcing", run_id)
                    self._ray.cancel(ref, force=True)
                    del self._force_at[run_id]
                continue
            try:
                code = int(self._ray.get(ref))
                reason = f"Ray task ended with code {code}"
            except self._ray.exceptions.TaskCancelledError:
                code, reason = None, "Ray task cancelled"
            except Exception as e:  # WorkerCrashedError, RayTaskError, ...
                code, reason = None, f"Ray task failed: {type(e).__name__}: {str(e)[:2000]}"
            ended.append(JobExit(run_id, code, reason))
            del self._refs[run_id]
            self._force_at.pop(run_id, None)
        return ended

    def cancel(self, run_id: int, grace_s: float) -> None:
        ref = self._refs.get(run_id)
        if ref is None or run_id in self._force_at:
            return
        self._ray.cancel(ref, force=False)
        self._force_at[run_id] = time.monotonic() + grace_s

    def active(self) -> set[int]:
        return set(self._refs)

    def shutdown(self, grace_s: float) -> list[int]:
        ids = list(self._refs)
        for run_id in ids:
            self.cancel(run_id, grace_s)
        deadline = time.monotonic() + grace_s
        while self._refs and time.monotonic() < deadline:
            self.poll()
            time.sleep(0.1)
        for ref in self._refs.values():
            self._ray.cancel(ref, force=True)
        self._refs.clear()
        return ids
