"""The ``ray`` executor against a local ``ray.init()``: a tiny real run succeeds, a long one cancels."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from server.settings import Settings
from tests.support.runs import long_run, metric_count, wait_for
from tests.support.server import TINY, Live, ThreadServer

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.timeout(300)


@pytest.fixture(scope="module")
def local_ray() -> Iterator[None]:
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=80 * 2**20)
    yield
    ray.shutdown()


@pytest.fixture
def live_ray(local_ray: None, make_settings: Callable[..., Settings]) -> Iterator[Live]:
    with ThreadServer(make_settings(executor="ray")) as lv:
        yield lv


def test_ray_executor_runs_and_cancels(live_ray: Live) -> None:
    run = live_ray.client.post("/api/runs", json={**TINY, "name": "on-ray"}).json()
    done = live_ray.wait_status(run["id"], {"succeeded", "failed"}, 240)
    assert done["status"] == "succeeded", done["error"]
    assert done["executor"] == "ray" and done["worker"].startswith("ray:")
    assert done["final"]["final/avg_len"] >= 1
    assert (
        len(live_ray.client.get(f"/api/runs/{run['id']}/episodes").json()) == TINY["budget"]["eval_episodes"]
    )

    long = live_ray.client.post("/api/runs", json=long_run(100_000)).json()
    live_ray.wait_status(long["id"], {"running"}, 60)
    wait_for(lambda: metric_count(live_ray.client, long["id"]) > 0, 120, "the first metrics")
    t0 = time.monotonic()
    live_ray.client.post(f"/api/runs/{long['id']}/cancel")
    cancelled = live_ray.wait_status(long["id"], {"cancelled", "failed", "succeeded"}, 30)
    assert cancelled["status"] == "cancelled", cancelled["error"]
    assert time.monotonic() - t0 < 10
