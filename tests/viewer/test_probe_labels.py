"""Issue 33: each free-dim slider says what its dim holds, from the run's own probes (``probes.json``).

The demo database's perceived run (n = 8, m = 6 on `reach_obstacle`, benchmarks.viewer_demo) gets its
``probes.json`` as a run's fit writes it (:func:`april.probes.write_probes`). Over HTTP the dashboard
serves it as one of the run's artifacts; a viewer client's sliders for dims 6 and 7 carry its labels,
while the semantic sliders keep their names.
"""

from __future__ import annotations

import json

import httpx
import pytest

from april.probes import ARTIFACT_PROBES, MIN_R2, read_probes
from benchmarks.viewer_demo import serve_dashboard, wait_ready
from benchmarks.viser_client import ViserWsClient
from server.settings import Settings
from server.viewer.app import start_viewer
from server.viewer.source import DatabaseSource


def test_the_dashboard_serves_the_runs_probes_with_one_label_a_dim(demo) -> None:
    with serve_dashboard(demo) as app:
        arts = httpx.get(f"{app.url}/api/runs/{demo.perceived_run}/artifacts", timeout=30).json()
        assert ARTIFACT_PROBES in {a["name"] for a in arts}
        got = httpx.get(f"{app.url}/api/runs/{demo.perceived_run}/artifacts/{ARTIFACT_PROBES}", timeout=30)
        assert got.status_code == 200
        probes = got.json()
        none = httpx.get(f"{app.url}/api/runs/{demo.gt_run}/artifacts/{ARTIFACT_PROBES}", timeout=30)
        assert none.status_code == 404 and ARTIFACT_PROBES in none.json()["detail"]
    assert (probes["n"], probes["m"]) == (8, 6)
    assert [d["dim"] for d in probes["dims"]] == list(range(8))
    names = {"gripper x", "gripper y", "gripper z", "goal x", "goal y", "goal z", "box x", "box y", "box z"}
    for d in probes["dims"]:
        assert set(d["r2_all"]) == names  # every quantity the simulator knows, the box included
        if d["holds"] is None:
            assert d["label"] == f"z{d['dim']} · nothing linear" and not d["r2"] >= MIN_R2
        else:
            assert d["r2"] >= MIN_R2 and d["label"] == f"z{d['dim']} · {d['holds']}, R² {d['r2']:.2f}"


@pytest.fixture
def viewer(demo):
    handle = start_viewer(
        Settings(database_url=demo.database_url, artifacts_dir=demo.artifacts_dir, viser_port=0)
    )
    yield handle
    handle.stop()


def test_the_free_dims_sliders_are_labelled_from_the_probes(viewer, demo) -> None:
    path = DatabaseSource(demo.database_url, demo.artifacts_dir).artifact(demo.perceived_run, ARTIFACT_PROBES)
    assert path is not None
    labels = read_probes(path)
    assert labels == {d["dim"]: d["label"] for d in json.loads(path.read_text())["dims"]}
    with ViserWsClient(viewer.url, headers=viewer.headers, search=f"?run={demo.perceived_run}"):
        (session,) = wait_ready(viewer.app, 1)
        shown = [s.label for s in session.sliders.sliders]
    assert shown[:6] == ["x (m)", "y (m)", "z (m)", "gx (m)", "gy (m)", "gz (m)"]
    assert shown[6:] == [labels[6], labels[7]]
    assert all(label.startswith(f"z{i} · ") for i, label in zip((6, 7), shown[6:], strict=True))
