"""Playback: step t shows the poses, images and numbers recorded at step t; play runs to the end."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

import numpy as np
import pytest

from april.config import CameraConfig
from april.envs import make
from server.viewer.frames import EpisodeRenderer
from server.viewer.playback import Playback, imagine, prepare_episode, upscale
from server.viewer.scene import build_scene
from tests.support.viewer import no_atomic
from tests.viewer.conftest import drive_oracle


@pytest.fixture(scope="module")
def obstacle_episode():
    return drive_oracle("reach_obstacle", seed=5, noise=0.6)


def _setup(server, record, **kw):
    env = make("reach_obstacle", render=False)
    env.reset(seed=0)
    scene = build_scene(server.scene, env.model, env.data, env.cfg.camera)
    view = prepare_episode(record, env.model, env.data, **kw)
    pb = Playback(scene, server.gui, no_atomic, np.zeros((64, 64, 3), np.uint8))
    pb.load(view)
    return env, scene, view, pb


def test_each_views_frustum_shows_its_own_frame(viser_server) -> None:
    """A two-view episode (env.camera.extra_azimuths): step t puts each view's rendered frame on its
    frustum, and the GUI image shows both views side by side."""
    cam = CameraConfig(extra_azimuths=(330.0,))
    record, _, _ = drive_oracle("reach", seed=2, camera=cam)
    assert record.frames is not None and record.frames.shape[-1] == 6
    env = make("reach", render=False, camera=cam)
    env.reset(seed=2)
    scene = build_scene(viser_server.scene, env.model, env.data, cam, image=np.zeros((64, 64, 6), np.uint8))
    pb = Playback(scene, viser_server.gui, no_atomic, np.zeros((64, 64, 3), np.uint8))
    pb.load(prepare_episode(record, env.model, env.data))
    try:
        for t in [record.length, 0, 1]:
            pb.show(t)
            np.testing.assert_array_equal(scene.cameras[0].image, record.frames[t][..., :3])
            np.testing.assert_array_equal(scene.cameras[1].image, record.frames[t][..., 3:])
            np.testing.assert_array_equal(pb.obs_image.image, upscale(record.frames[t]))
        assert not np.array_equal(record.frames[0][..., :3], record.frames[0][..., 3:])
    finally:
        env.close()


def test_step_t_sets_the_poses_recorded_at_step_t(viser_server, obstacle_episode) -> None:
    record, xpos, xquat = obstacle_episode
    assert record.length >= 4
    env, scene, view, pb = _setup(viser_server, record)
    try:
        for t in [record.length, 0, 2, 1, record.length - 1]:
            pb.show(t)
            for name, frame in scene.bodies.items():
                # MuJoCo's xpos after mj_step lags the integrated qpos by one substep (sub-µm here)
                b = scene.body_ids[name]
                np.testing.assert_allclose(frame.position, xpos[t][b], atol=1e-6, err_msg=f"{name} at t={t}")
                np.testing.assert_allclose(abs(np.dot(frame.wxyz, xquat[t][b])), 1.0, atol=1e-6)
            np.testing.assert_allclose(scene.bodies["obstacle0"].position, record.obstacle["pos"])
            np.testing.assert_allclose(scene.gripper.position, record.states[t][:3])
            np.testing.assert_allclose(scene.goal.position, record.goal)
            assert len(pb.trail.points) == max(t, 1)
            np.testing.assert_allclose(
                pb.trail.points[-1][1], record.states[t][:3] if t else record.states[0][:3]
            )
            np.testing.assert_allclose(pb.goal_line.points[0], [record.states[t][:3], record.goal])
            np.testing.assert_array_equal(pb.obs_image.image, upscale(record.frames[t]))
            np.testing.assert_array_equal(scene.camera.image, record.frames[t])
            assert int(pb.timestep.value) == t
            if t < record.length:
                assert f"reward r_t = {-1 if record.rewards[t] < -0.5 else 0}" in pb.step_info.content
                assert "-0 " not in pb.step_info.content + " " and "-0," not in pb.step_info.content
        # static bodies are posed once per episode, the arm's every step
        assert "table0" not in pb._moving and "obstacle0" not in pb._moving
        assert "robot0:shoulder_pan_link" in pb._moving
    finally:
        pb.close()


def test_a_new_episodes_label_goes_out_with_its_first_frame(viser_server, obstacle_episode) -> None:
    """Issue 36.8: the label changed 1.8-3.1 s before the image did (it was sent at once, the frame
    after the episode was prepared). viser sends a change at once unless it is inside an atomic
    group, so the label must change only inside the group that draws the new episode's first frame:
    at every group's start and end, and after load, a label of episode B sits beside B's frame."""
    record_a, _, _ = obstacle_episode
    record_b, _, _ = drive_oracle("reach_obstacle", seed=9, noise=0.3)
    assert not np.array_equal(record_a.frames[0], record_b.frames[0])
    env = make("reach_obstacle", render=False)
    env.reset(seed=0)
    scene = build_scene(viser_server.scene, env.model, env.data, env.cfg.camera)
    seen: list[tuple[str, str, bool]] = []  # (where, label, shows B's first frame)
    holder: dict[str, Playback] = {}

    def look(where: str) -> None:
        pb = holder["pb"]
        frame_b = pb.obs_image.image is not None and np.array_equal(
            pb.obs_image.image, upscale(record_b.frames[0])
        )
        seen.append((where, pb.info.content, frame_b))

    @contextlib.contextmanager
    def atomic() -> Iterator[None]:
        look("group start")
        yield
        look("group end")

    pb = Playback(scene, viser_server.gui, atomic, np.zeros((64, 64, 3), np.uint8))
    holder["pb"] = pb
    try:
        pb.load(prepare_episode(record_a, env.model, env.data))
        label_a = pb.info.content
        seen.clear()
        pb.load(prepare_episode(record_b, env.model, env.data))
        look("after load")
        label_b = pb.info.content
        assert label_b != label_a and f"#{record_b.index}" in label_b
        wrong = [(w, lab) for w, lab, frame_b in seen if lab == label_b and not frame_b]
        assert not wrong, f"episode B's label beside another frame: {wrong}"
        assert ("group end", label_b, True) in seen
    finally:
        pb.close()
        env.close()


def test_play_reaches_the_last_step_and_stops(viser_server, obstacle_episode) -> None:
    record, _, _ = obstacle_episode
    env, scene, view, pb = _setup(viser_server, record)
    try:
        pb.fps.value = 60
        start = time.perf_counter()
        pb.play()
        while pb.playing and time.perf_counter() - start < 10:
            time.sleep(0.01)
        assert not pb.playing
        assert pb.t == record.length
        assert f"t = {record.length} / {record.length}" in pb.step_info.content
        # a step back and forward through the buttons' handler
        pb.show(pb.t - 1)
        assert pb.t == record.length - 1
    finally:
        pb.close()


def test_gp_imagination_starts_at_the_real_start_and_tracks_it(
    viser_server, obstacle_episode, small_gp
) -> None:
    record, _, _ = obstacle_episode
    gp, _ = small_gp
    env, scene, view, pb = _setup(viser_server, record, gp=gp)
    try:
        real = np.asarray(record.states)[:, :3]
        np.testing.assert_allclose(view.imagined[0], real[0])
        assert view.imagined.shape == real.shape
        assert np.all(np.diff(view.imagined_std, axis=0) >= 0)  # accumulated: never shrinks
        assert view.imagined_std[-1].min() > 0
        # the GP's own one-step means, chained by hand: the same trajectory
        p = real[0].copy()
        for t, a in enumerate(record.actions):
            mean, _ = gp.predict(p[None], np.asarray(a)[None])
            p = p + mean[0]
            np.testing.assert_allclose(view.imagined[t + 1], p, atol=1e-9)
        # a fitted GP follows the real gripper: far closer than the distance travelled
        travelled = np.linalg.norm(real[-1] - real[0])
        assert np.linalg.norm(view.imagined[-1] - real[-1]) < 0.5 * travelled
        names = [h.name for h in pb.imagined]
        assert names == ["/world/imagined/trail", "/world/imagined/sigma2"]
        np.testing.assert_allclose(pb.imagined[1].batched_positions, view.imagined, atol=1e-6)
        pb.show(2)
        np.testing.assert_allclose(pb.imagined_now.position, view.imagined[2])
        assert "GP imagined vs real" in pb.step_info.content
    finally:
        pb.close()


def test_imagine_with_zero_actions_stays_near_start(small_gp) -> None:
    gp, _ = small_gp
    start = np.array([1.34, 0.75, 0.53])
    path, std = imagine(gp, start, np.zeros((5, 3)))
    assert np.linalg.norm(path[-1] - start) < 0.02


def test_frames_are_rendered_from_the_recorded_state_when_not_stored(obstacle_episode) -> None:
    record, _, _ = obstacle_episode
    stored = record.frames
    bare = type(record)(**{**record.__dict__, "frames": None})
    renderer = EpisodeRenderer(make("reach_obstacle").cfg)
    try:
        env = make("reach_obstacle", render=False)
        view = prepare_episode(bare, env.model, env.data, render=renderer.render)
    finally:
        renderer.close()
    assert view.frames.shape == stored.shape
    diff = np.abs(view.frames.astype(int) - stored.astype(int))
    assert diff.mean() < 0.5, f"re-rendered frames differ from the observed ones by {diff.mean():.2f}"


def test_an_episode_without_joint_positions_is_refused_with_the_fix(obstacle_episode) -> None:
    record, _, _ = obstacle_episode
    bare = type(record)(**{**record.__dict__, "qpos": []})
    env = make("reach_obstacle", render=False)
    with pytest.raises(ValueError, match="qpos must be"):
        prepare_episode(bare, env.model, env.data)
