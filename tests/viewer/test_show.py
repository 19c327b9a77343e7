"""Switching the open viewer tab to another episode in place (issue 22): POST /api/viewer/show over
real HTTP to the dashboard, a real viser websocket client posing as the Run page's iframe."""

from __future__ import annotations

import httpx

from benchmarks.viser_client import ViserWsClient
from server.viewer.source import EpisodeInfo, default_episode
from tests.support import viewer as fixtures
from tests.support.viewer import session_for_tab

api_dashboard, live_demo = fixtures.api_dashboard, fixtures.live_demo  # the fixtures this module uses


def _info(i: int, length: int, phase: str = "eval") -> EpisodeInfo:
    return EpisodeInfo(id=i, run_id=1, phase=phase, index=i, length=length, success=True)


def test_the_default_episode_is_not_a_one_step_one() -> None:
    assert default_episode([]) is None
    assert default_episode([_info(1, 1), _info(2, 7), _info(3, 12)]).id == 2  # the first with > 1 step
    assert default_episode([_info(1, 1), _info(2, 1)]).id == 1  # all 1-step: the longest (the first)
    assert default_episode([_info(1, 0), _info(2, 1)]).id == 2


def test_show_switches_the_open_tab_without_a_new_connection(api_dashboard, live_demo) -> None:
    run = live_demo.perceived_run
    first, second = live_demo.episodes[run][:2]
    v = api_dashboard.state.viewer
    with ViserWsClient(v.url, headers=v.headers, search=f"?run={run}&episode={first}&tab=showtest01") as c:
        s = session_for_tab(api_dashboard, "showtest01")
        assert s.episode_pick.value.endswith(f"(id {first})")
        scene_root = s.scene.root
        info = c.find("timestep")  # any panel element: the same element must survive the switch
        r = httpx.post(
            f"{api_dashboard.url}/api/viewer/show", json={"tab": "showtest01", "run": run, "episode": second}
        )
        assert r.status_code == 200 and r.json() == {"status": "shown", "run": run, "episode": second}
        assert s.episode_pick.value.endswith(f"(id {second})")
        assert s.playback.view.record.index == live_demo_index(api_dashboard, run, second)
        assert s.scene.root is scene_root  # the scene was kept, not rebuilt
        assert c.find("timestep").uuid == info.uuid  # and the panel too
        assert len(v.app.sessions) >= 1 and s.client.client_id in v.app.sessions  # the same connection
        assert s.switch_ms and s.switch_ms[-1] > 0


def live_demo_index(app, run: int, episode: int) -> int:
    return httpx.get(f"{app.url}/api/runs/{run}/episodes/{episode}").json()["index"]


def test_a_show_before_the_tab_connects_opens_it_there(api_dashboard, live_demo) -> None:
    run = live_demo.perceived_run
    second = live_demo.episodes[run][1]
    r = httpx.post(
        f"{api_dashboard.url}/api/viewer/show", json={"tab": "pendingtab01", "run": run, "episode": second}
    )
    assert r.status_code == 200 and r.json()["status"] == "pending"
    v = api_dashboard.state.viewer
    with ViserWsClient(v.url, headers=v.headers, search=f"?run={run}&tab=pendingtab01"):
        s = session_for_tab(api_dashboard, "pendingtab01")
        assert s.episode_pick.value.endswith(f"(id {second})")


def test_show_refuses_bad_input_with_a_clear_4xx(api_dashboard, live_demo) -> None:
    url = f"{api_dashboard.url}/api/viewer/show"
    gt_ep = live_demo.episodes[live_demo.gt_run][0]
    r = httpx.post(url, json={"tab": "showtest01", "run": live_demo.perceived_run, "episode": gt_ep})
    assert r.status_code == 404 and "not one of run" in r.text
    assert httpx.post(url, json={"tab": "showtest01", "run": 999_999}).status_code == 404
    assert httpx.post(url, json={"tab": "no!", "run": live_demo.perceived_run}).status_code == 422
    assert httpx.post(url, json={"tab": "showtest01", "run": 2**63}).status_code == 422
    assert httpx.post(url, json={"tab": "showtest01", "run": 1, "extra": 1}).status_code == 422


def test_show_without_a_viewer_is_a_409_that_says_so(tmp_path) -> None:
    from fastapi.testclient import TestClient

    from server.main import create_app
    from server.settings import Settings

    settings = Settings(
        database_url=f"sqlite:///{tmp_path / 'experiments.db'}",
        artifacts_dir=tmp_path / "artifacts",
        viewer=False,
        dispatcher=False,
        web_dist=tmp_path / "no-web",
    )
    with TestClient(create_app(settings), base_url="http://127.0.0.1", client=("127.0.0.1", 50000)) as c:
        r = c.post("/api/viewer/show", json={"tab": "notabhere01", "run": 1, "episode": 1})
        assert r.status_code == 409 and "not running" in r.text and "APRIL_VIEWER=false" in r.text
