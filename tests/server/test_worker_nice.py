"""Local workers run APRIL_WORKER_NICE nicer than the server (issue 23: training must not starve the
dashboard): the executor renices a worker as soon as it exists, the worker renices itself before its
first thread, and every thread it starts (torch's included) inherits it."""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from server.jobs.local import LocalExecutor
from server.jobs.worker import Job, lower_priority
from server.settings import Settings
from tests.support.runs import long_run, metric_count, wait_for, worker_pid
from tests.support.server import ThreadServer

pytestmark = pytest.mark.timeout(300)


def _nice_of_threads(pid: int) -> dict[int, int]:
    """Every thread of a process → its niceness (field 19 of /proc/<pid>/task/<tid>/stat)."""
    out = {}
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue  # a thread that ended meanwhile
        out[int(task.name)] = int(fields[16])
    return out


def _expected(nice: int) -> int:
    return min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice)


def test_the_setting_defaults_to_10_and_is_read_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    assert Settings().worker_nice == 10
    assert "niceness" in (Settings.model_fields["worker_nice"].description or "")
    monkeypatch.setenv("APRIL_WORKER_NICE", "0")
    assert Settings().worker_nice == 0
    monkeypatch.setenv("APRIL_WORKER_NICE", "20")
    with pytest.raises(ValueError):
        Settings()


def test_the_executor_starts_a_worker_that_nice(tmp_path: Path) -> None:
    """The child is reniced before submit returns (its imports run niced too); nice 0 leaves it as is."""
    for nice in (3, 0):
        executor = LocalExecutor(nice=nice)
        # a database without tables: the worker fails to start its run and exits, after a second or two
        job = Job(run_id=1, database_url=f"sqlite:///{tmp_path / f'empty{nice}.db'}", artifacts_dir=str(tmp_path),
                  watch_parent=False)  # fmt: skip
        pid = int(executor.submit(job))
        try:
            assert os.getpriority(os.PRIO_PROCESS, pid) == _expected(nice)
        finally:
            deadline = time.monotonic() + 120
            while executor.active() and time.monotonic() < deadline:
                executor.poll()
                time.sleep(0.1)
            executor.shutdown(1.0)


def test_lower_priority_never_lowers_and_never_raises() -> None:
    own = os.getpriority(os.PRIO_PROCESS, 0)
    lower_priority(max(own - 1, 0))  # not permitted to an unprivileged process; a no-op here
    assert os.getpriority(os.PRIO_PROCESS, 0) == own
    lower_priority(5, pid=2**22 + 12345)  # no such process: a warning, no exception


def test_a_started_workers_threads_are_as_nice_as_the_setting_says(
    make_settings: Callable[..., Settings],
) -> None:
    with ThreadServer(make_settings(worker_nice=4)) as live:
        run = live.client.post("/api/runs", json=long_run(100_000)).json()
        pid = worker_pid(live, run["id"])
        wait_for(
            lambda: metric_count(live.client, run["id"]) > 0, 180, "the first metrics (torch's threads up)"
        )
        threads = _nice_of_threads(pid)
        assert len(threads) >= 2, threads  # the parent watcher at least
        assert set(threads.values()) == {_expected(4)}, threads
        assert live.client.post(f"/api/runs/{run['id']}/cancel").status_code == 200
        live.wait_status(run["id"], {"cancelled", "failed", "succeeded"}, 60)


def test_the_niceness_is_the_servers_plus_the_setting_at_most_19(monkeypatch: pytest.MonkeyPatch) -> None:
    """What the tests above check against the test process's own niceness, with it made 0 and 18
    (under `nice -n 19` every expected value is 19)."""
    calls: list[tuple[int, int, int]] = []
    own = {"nice": 0}
    monkeypatch.setattr(os, "getpriority", lambda which, who: own["nice"] if who == 0 else 0)
    monkeypatch.setattr(os, "setpriority", lambda which, who, value: calls.append((which, who, value)))
    assert LocalExecutor(nice=10).worker_niceness() == 10 and LocalExecutor(nice=0).worker_niceness() == 0
    own["nice"] = 18
    assert LocalExecutor(nice=10).worker_niceness() == 19 and LocalExecutor(nice=0).worker_niceness() == 18
    lower_priority(7, pid=4321)  # that process is at 0 (the fake above): raised to 7
    lower_priority(0, pid=4321)  # already at least that nice: left alone
    assert calls == [(os.PRIO_PROCESS, 4321, 7)]
