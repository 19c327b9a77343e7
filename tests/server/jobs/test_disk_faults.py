"""Disk faults on the real pipeline (issue 23): a full file system at an artifact write (a real
size-limited tmpfs filled to the last page while a run executes) and a truncated checkpoint a resume
must read. Each checks the metric rows (none lost, none twice, the event log saying what the table
holds) and what the user sees: the run's state, its error's first line, the API still answering."""

from __future__ import annotations

import errno
import os
import shutil
import signal
import subprocess
from collections import Counter
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest
import torch

from april.metrics import RL_BUFFER_EPISODES
from april.pipeline import CHECKPOINT
from server.settings import Settings
from tests.support.runs import event_points, long_run, metric_rows, pid_alive, wait_for
from tests.support.server import Live, ThreadServer

pytestmark = pytest.mark.timeout(600)

ITERATIONS = 40


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 64 MiB tmpfs mounted for the test (the run folders go there; the database stays on disk)."""
    mnt = tmp_path / "small-disk"
    mnt.mkdir()
    if os.geteuid() != 0:
        pytest.skip(
            f"a size-limited tmpfs needs root to mount (uid {os.geteuid()}); no full disk to test here"
        )
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m,mode=0755", "tmpfs", str(mnt)],
                       capture_output=True, text=True)  # fmt: skip
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs CAP_SYS_ADMIN): {r.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def fill(folder: Path) -> Path:
    """Write a file until the file system says ENOSPC (1 MiB, then 4 KiB pieces): no page is left."""
    filler = folder / "filler.bin"
    with open(filler, "wb", buffering=0) as f:
        for chunk in (1 << 20, 4096):
            try:
                while True:
                    f.write(b"\xff" * chunk)
            except OSError as e:
                assert e.errno == errno.ENOSPC, e
    assert shutil.disk_usage(folder).free < 8192, shutil.disk_usage(folder)
    return filler


def rl_step(client: httpx.Client, run_id: int) -> int:
    s = client.get(f"/api/runs/{run_id}/metrics", params={"keys": RL_BUFFER_EPISODES}).json()["series"]
    return (s.get(RL_BUFFER_EPISODES) or {"steps": [0]})["steps"][-1]


def assert_consistent(live: Live, run_id: int) -> list[tuple[str, int]]:
    """No metric row twice, and the event log announces exactly the rows the table holds."""
    rows = metric_rows(live.settings.db_path, run_id)  # type: ignore[arg-type]
    twice = [kv for kv, n in Counter(rows).items() if n > 1]
    assert not twice, twice[:10]
    with httpx.Client(base_url=live.url, timeout=httpx.Timeout(10, read=60)) as c:
        points = event_points(c, run_id)
    assert sorted(points) == sorted(rows)
    return rows


def assert_complete_after_retry(live: Live, run_id: int) -> None:
    done = live.wait_status(run_id, {"succeeded", "failed"}, 400)
    assert done["status"] == "succeeded", done["error"]
    rows = assert_consistent(live, run_id)
    steps = sorted(s for k, s in rows if k == RL_BUFFER_EPISODES)
    assert steps == list(range(1, ITERATIONS + 1))  # none lost, none twice


def test_a_full_disk_at_an_artifact_write_fails_the_run_clearly_and_a_retry_resumes(
    make_settings: Callable[..., Settings], small_disk: Path
) -> None:
    settings = make_settings(artifacts_dir=small_disk / "artifacts")
    with ThreadServer(settings) as lv:
        run = lv.client.post("/api/runs", json=long_run(ITERATIONS, name="full disk")).json()
        wait_for(lambda: rl_step(lv.client, run["id"]) >= 4, 300, "the run to pass two checkpoints")
        filler = fill(small_disk)  # the next checkpoint (or log line, or episode file) has no room
        done = lv.wait_status(run["id"], {"failed", "succeeded"}, 300)
        assert done["status"] == "failed", done
        first = done["error"].splitlines()[0]
        assert first.startswith("disk full: the file system holding ") and "free space and retry" in first, (
            first
        )
        assert "--- log tail ---" in done["error"]
        # the last complete checkpoint survived the failed write (it is replaced atomically)
        ckpt = torch.load(settings.run_dir(run["id"]) / CHECKPOINT, map_location="cpu", weights_only=True)
        assert ckpt["iteration"] >= 2
        rows_at_failure = assert_consistent(lv, run["id"])
        assert rows_at_failure and max(s for k, s in rows_at_failure if k == RL_BUFFER_EPISODES) >= 4
        pid = int(done["worker"] or 0)
        assert pid and wait_for(lambda: not pid_alive(pid), 30, "the worker to exit")
        # the API keeps answering about the run, the disk still full
        assert lv.client.get("/api/health").status_code == 200
        assert lv.client.get(f"/api/runs/{run['id']}/log").status_code == 200
        assert metric_rows(lv.settings.db_path, run["id"]) == rows_at_failure  # type: ignore[arg-type]
        # space freed: the retry resumes from that checkpoint and completes with every point once
        filler.unlink()
        assert lv.client.post(f"/api/runs/{run['id']}/retry").status_code == 200
        assert_complete_after_retry(lv, run["id"])
        log = lv.client.get(f"/api/runs/{run['id']}/log", params={"tail": 2000}).text
        assert f"resumes after iteration {ckpt['iteration']} (" in log, log[-2000:]


def test_a_truncated_checkpoint_is_refused_with_what_to_do_and_changes_nothing(
    make_settings: Callable[..., Settings],
) -> None:
    settings = make_settings()
    with ThreadServer(settings) as lv:
        run = lv.client.post("/api/runs", json=long_run(ITERATIONS, name="truncated")).json()
        wait_for(lambda: rl_step(lv.client, run["id"]) >= 4, 300, "the run to pass two checkpoints")
        pid = int(lv.client.get(f"/api/runs/{run['id']}").json()["worker"])
        os.kill(pid, signal.SIGKILL)
        killed = lv.wait_status(run["id"], {"failed"}, 60)
        assert "SIGKILL" in killed["error"], killed["error"]
        rows_before = assert_consistent(lv, run["id"])
        path = settings.run_dir(run["id"]) / CHECKPOINT
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])  # as a disk error or a copy cut short leaves it
        assert lv.client.post(f"/api/runs/{run['id']}/retry").status_code == 200
        done = lv.wait_status(run["id"], {"failed", "succeeded"}, 120)
        assert done["status"] == "failed" and done["attempts"] == 2, done
        first = done["error"].splitlines()[0]
        assert first.startswith("could not start: CheckpointUnreadable: the run's checkpoint policy.pt "), (
            first
        )
        assert f"({len(data) // 2} bytes)" in first and "Nothing stored was changed" in first, first
        assert f"Delete {path} and retry" in first, first
        assert "Traceback" not in done["error"], done["error"]
        assert assert_consistent(lv, run["id"]) == rows_before  # the resume dropped nothing
        # as the message says: delete it and retry — the run starts over and completes once
        path.unlink()
        assert lv.client.post(f"/api/runs/{run['id']}/retry").status_code == 200
        assert_complete_after_retry(lv, run["id"])
