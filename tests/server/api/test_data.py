"""Metrics, episodes and artifacts written by the worker's DBSink, read back through real HTTP."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from april.metrics import EVAL_LEN, RL_LOSS, EpisodeRecord
from server.jobs.sink import DBSink
from server.store import crud
from server.store.db import make_engine, read_session
from tests.support.server import Live


def _sink(live: Live, run_id: int) -> DBSink:
    return DBSink(
        make_engine(live.settings.database_url), run_id, live.settings.run_dir(run_id), background=False
    )


def _record(index: int, frames: bool) -> EpisodeRecord:
    T = 3
    return EpisodeRecord(
        phase="eval", index=index, length=T, success=index % 2 == 0, goal=[1.3, 0.7, 0.5],
        states=[[0.1 * t] * 6 for t in range(T + 1)], actions=[[0.0, 0.1, -0.1]] * T, rewards=[-1.0] * T,
        qpos=[[0.0] * 15] * (T + 1),
        frames=np.full((T + 1, 8, 8, 3), index, dtype=np.uint8) if frames else None,
    )  # fmt: skip


def test_metrics_series_since_step_and_downsampling(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    sink = _sink(live, run_id)
    for step in range(1000):
        sink.metric(RL_LOSS, 1.0 / (step + 1), step)
        if step % 100 == 0:
            sink.metric(EVAL_LEN, 50.0 - step / 100, step)
    sink.close()
    body = live.client.get(f"/api/runs/{run_id}/metrics").json()
    assert set(body["series"]) == {RL_LOSS, EVAL_LEN} and body["last_step"] == 999
    loss = body["series"][RL_LOSS]
    assert loss["steps"] == list(range(1000)) and loss["values"][9] == pytest.approx(0.1)
    assert body["series"][EVAL_LEN]["values"] == [50.0 - i for i in range(10)]
    body = live.client.get(f"/api/runs/{run_id}/metrics", params={"keys": EVAL_LEN, "since_step": 500}).json()
    assert list(body["series"]) == [EVAL_LEN] and body["series"][EVAL_LEN]["steps"] == [600, 700, 800, 900]
    body = live.client.get(f"/api/runs/{run_id}/metrics", params={"keys": RL_LOSS, "max_points": 100}).json()
    steps = body["series"][RL_LOSS]["steps"]
    assert body["downsampled"] and 90 <= len(steps) <= 101 and steps[0] == 0 and steps[-1] == 999
    assert live.client.get(f"/api/runs/{run_id}/metric-keys").json() == sorted([RL_LOSS, EVAL_LEN])


def test_series_come_back_in_step_order_whatever_the_write_order(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    sink = _sink(live, run_id)
    order = [5, 3, 9, 0, 7, 1]
    for step in order:
        sink.metric("b", float(step), step)
        sink.metric("a", -float(step), step)
        sink.flush()
    sink.close()
    for params in ({}, {"max_points": 100}, {"keys": "a,b", "since_step": 0}):
        series = live.client.get(f"/api/runs/{run_id}/metrics", params=params).json()["series"]
        want = sorted(s for s in order if s > params.get("since_step", -1))
        assert list(series) == ["a", "b"]
        assert series["b"]["steps"] == want and series["b"]["values"] == [float(s) for s in want]
        assert series["a"]["values"] == [-float(s) for s in want]


def test_non_finite_values_are_stored_and_served_as_null(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    sink = _sink(live, run_id)
    for step, v in enumerate([1.0, float("nan"), float("inf"), -float("inf"), 2.0]):
        sink.metric(RL_LOSS, v, step)
    sink.close()
    series = live.client.get(f"/api/runs/{run_id}/metrics").json()["series"][RL_LOSS]
    assert series["steps"] == [0, 1, 2, 3, 4] and series["values"] == [1.0, None, None, None, 2.0]
    with read_session(make_engine(live.settings.database_url)) as session:  # what SSE streams
        (event,) = [e for e in crud.events_after(session, after_id=0, run_id=run_id) if e.kind == "metrics"]

    def strict(token: str) -> None:
        raise AssertionError(f"{token} is not JSON")

    assert [p[2] for p in json.loads(event.data, parse_constant=strict)["points"]] == [
        1.0,
        None,
        None,
        None,
        2.0,
    ]


def test_episodes_with_frames_in_npz(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    sink = _sink(live, run_id)
    for i in range(3):
        sink.episode(_record(i, frames=i < 2))
    sink.close()
    eps = live.client.get(f"/api/runs/{run_id}/episodes").json()
    assert [(e["index"], e["length"], e["success"]) for e in eps] == [
        (0, 3, True),
        (1, 3, False),
        (2, 3, True),
    ]
    assert eps[0]["trajectory"] is None and eps[2]["frames_path"] is None
    one = live.client.get(f"/api/runs/{run_id}/episodes/{eps[1]['id']}").json()
    assert one["trajectory"]["actions"][0] == [0.0, 0.1, -0.1] and "frames" not in one["trajectory"]
    r = live.client.get(f"/api/runs/{run_id}/episodes/{eps[1]['id']}/frames")
    assert r.status_code == 200
    path = Path(eps[1]["frames_path"])
    assert path.is_relative_to(live.settings.run_dir(run_id))
    frames = np.load(path)["frames"]
    assert frames.shape == (4, 8, 8, 3) and frames.dtype == np.uint8 and int(frames.max()) == 1
    assert live.client.get(f"/api/runs/{run_id}/episodes/{eps[2]['id']}/frames").status_code == 404
    assert live.client.get(f"/api/runs/{run_id}/episodes/99999").status_code == 404


def test_artifacts_recorded_served_and_traversal_refused(live: Live) -> None:
    run_id = live.client.post("/api/runs", json={}).json()["id"]
    run_dir = live.settings.run_dir(run_id)
    run_dir.mkdir(parents=True)
    data = b"checkpoint bytes" * 100
    (run_dir / "policy.pt").write_bytes(data)
    secret = live.settings.artifacts_dir.parent / "secret.txt"
    secret.write_text("not yours")
    sink = _sink(live, run_id)
    sink.artifact("policy.pt", run_dir / "policy.pt")
    sink.artifact("outside", secret)  # recorded, but never served: it lies outside the artifacts folder
    sink.close()
    arts = {a["name"]: a for a in live.client.get(f"/api/runs/{run_id}/artifacts").json()}
    assert arts["policy.pt"]["size"] == len(data)
    assert arts["policy.pt"]["sha256"] == hashlib.sha256(data).hexdigest()
    r = live.client.get(f"/api/runs/{run_id}/artifacts/policy.pt")
    assert r.status_code == 200 and r.content == data
    assert live.client.get(f"/api/runs/{run_id}/artifacts/outside").status_code == 403
    assert live.client.get(f"/api/runs/{run_id}/artifacts/missing.pt").status_code == 404
    for name in ["..%2F..%2Fsecret.txt", "%2Fetc%2Fpasswd", "a%2F..%2F..%2Fsecret.txt", "..%5Csecret.txt"]:
        r = live.client.get(f"/api/runs/{run_id}/artifacts/{name}")
        assert r.status_code == 400, (name, r.status_code, r.text)
        assert "refused" in r.json()["detail"]
    (run_dir / "run.log").write_text("line 1\nline 2\nline 3\n")
    assert live.client.get(f"/api/runs/{run_id}/log", params={"tail": 2}).text == "line 2\nline 3"
