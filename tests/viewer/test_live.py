"""Ask the policy a question (issue 22): a goal drag, sent as viser's own transform-control message
over a real websocket, makes the run's policy step the real MuJoCo env towards the dragged goal; the
live episode is recorded into the run's episodes and served by the episodes API."""

from __future__ import annotations

import httpx
import numpy as np

from benchmarks.viser_client import ViserWsClient
from server.viewer.scene import ROOT
from tests.support import viewer as fixtures
from tests.support.viewer import session_for_tab

api_dashboard, live_demo = fixtures.api_dashboard, fixtures.live_demo  # the fixtures this module uses

GOAL = f"{ROOT}/live/goal_control"
BOX = f"{ROOT}/live/box_control"


def _client(app, run: int, tab: str) -> ViserWsClient:
    v = app.state.viewer
    return ViserWsClient(v.url, headers=v.headers, search=f"?run={run}&tab={tab}")


def test_dragging_the_goal_steps_the_perceived_policy_and_records_a_live_episode(
    api_dashboard, live_demo
) -> None:
    run = live_demo.perceived_run
    with _client(api_dashboard, run, "livetest01") as c:
        s = session_for_tab(api_dashboard, "livetest01")
        c.wait_for(lambda: any(g.label == "Start live policy" for g in c.gui.values()), what="the live panel")
        c.click("Start live policy")
        # reach_obstacle: the box can be dragged too
        c.wait_for(
            lambda: {GOAL, BOX} <= set(c.transform_controls), timeout=60, what="the transform controls"
        )
        live = s.live.live
        assert live is not None and live.steps_taken == 0  # nothing moves before a question is asked
        target = live.goal + np.array([0.04, -0.05, 0.03])
        box = live.box + np.array([0.0, 0.0, 0.05])
        c.drag(BOX, tuple(box))
        c.drag(GOAL, tuple(target))
        c.wait_for(
            lambda: live.steps_taken >= 3 and np.allclose(live.goal, target), timeout=30, what="3 live steps"
        )
        np.testing.assert_allclose(live.env.goal, target)  # the real env's goal is where it was dropped
        np.testing.assert_allclose(live.env.model.body_pos[live._box_body], box)
        np.testing.assert_allclose(s.scene.goal.position, target)  # the true goal marker follows
        assert s.scene.perceived_goal.visible and s.scene.perceived_gripper.visible  # m = 6: both drawn
        assert "perceived vs true: gripper" in s.live.status.content and " cm" in s.live.status.content
        assert s.live.decoded_image is not None and s.live.decoded_image.image.shape == (256, 256, 3)
        assert all(ms > 0 for ms in live.step_ms)
        c.wait_for(lambda: live.done, timeout=30, what="the live episode's end")
        c.click("live controls", "Record this episode")
        c.wait_for(lambda: s.live.recorded, timeout=30, what="the recorded episode")
        ep_id = s.live.recorded[0]
    eps = httpx.get(f"{api_dashboard.url}/api/runs/{run}/episodes", params={"phase": "live"}).json()
    assert [e["id"] for e in eps] == [ep_id]
    one = httpx.get(f"{api_dashboard.url}/api/runs/{run}/episodes/{ep_id}").json()
    traj = one["trajectory"]
    np.testing.assert_allclose(traj["goal"], target)
    np.testing.assert_allclose(traj["obstacle"]["pos"], box)
    assert eps[0]["length"] == len(traj["actions"]) >= 3 and len(traj["states"]) == len(traj["actions"]) + 1
    assert len(traj["perceived"]) == len(traj["states"])  # φ_enc per step, as the test episodes keep it
    assert eps[0]["frames_path"]  # stored with its frames, like the other recorded episodes


def test_a_ground_truth_run_acts_on_the_state_and_says_so(api_dashboard, live_demo) -> None:
    run = live_demo.gt_run
    with _client(api_dashboard, run, "livetest02") as c:
        s = session_for_tab(api_dashboard, "livetest02")
        assert "ground-truth state s̄" in s.live.intro.content
        assert s.live.decoded_image is None  # nothing to decode
        c.wait_for(lambda: any(g.label == "Start live policy" for g in c.gui.values()), what="the live panel")
        c.click("Start live policy")
        c.wait_for(lambda: GOAL in c.transform_controls, timeout=60, what="the goal's transform controls")
        live = s.live.live
        target = live.goal + np.array([-0.05, 0.05, 0.0])
        c.drag(GOAL, tuple(target))
        c.wait_for(lambda: live.steps_taken >= 2, timeout=30, what="2 live steps")
        x = live._x  # the policy's input is s̄ itself: the gripper and the dragged goal
        np.testing.assert_allclose(x[3:], target)
        np.testing.assert_allclose(x[:3], live.env.gripper_pos)
        assert not s.scene.perceived_goal.visible
        # Reset arm: a new live episode from the start pose (joints and mocap target), goal kept
        started = live.episodes_started
        c.click("live controls", "Reset arm")
        c.wait_for(lambda: live.episodes_started > started, timeout=30, what="the reset")
        with live._rec_lock:
            first_qpos = live._rec["qpos"][0]
        np.testing.assert_allclose(first_qpos, live._start[0])
        np.testing.assert_allclose(live.env.goal, target)


def test_a_start_that_outlasts_its_wait_says_so_and_a_second_press_starts(
    api_dashboard, live_demo, monkeypatch
) -> None:
    from server.viewer import live as live_module

    run = live_demo.gt_run
    with _client(api_dashboard, run, "livetest03") as c:
        s = session_for_tab(api_dashboard, "livetest03")
        c.wait_for(lambda: any(g.label == "Start live policy" for g in c.gui.values()), what="the live panel")
        monkeypatch.setattr(live_module, "START_TIMEOUT_S", 0.0)  # no env starts in no time
        c.click("Start live policy")
        c.wait_for(lambda: "did not start" in s.live.status.content, timeout=30, what="the busy message")
        assert s.live.live is None and not s.live.gizmos and GOAL not in c.transform_controls
        monkeypatch.setattr(live_module, "START_TIMEOUT_S", 300.0)
        c.click("Start live policy")
        c.wait_for(lambda: GOAL in c.transform_controls, timeout=60, what="the goal's transform controls")
        assert s.live.live is not None and s.live.live.goal is not None
