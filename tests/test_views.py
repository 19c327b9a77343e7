"""Several camera views per observation (`env.camera.extra_azimuths`): the env, the auto-encoder,
the reconstructions grid and the viewer's images, on real renders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from april.config import CameraConfig, ConfigError, EnvConfig, PerceptionConfig, load_config
from april.envs import make
from april.envs.dataset import collect_random
from april.envs.render import tile_views
from april.envs.visibility import goal_pixels
from april.metrics import MemorySink
from april.perception import ARTIFACT_MODEL, ARTIFACT_RECONSTRUCTIONS, PerceptionModel, train_perception
from server.viewer.playback import UPSCALE, upscale

TWO = {"camera": {"extra_azimuths": [330.0]}}


def test_extra_azimuths_are_validated_per_item() -> None:
    assert CameraConfig().views == 1 and CameraConfig(extra_azimuths=(240, 330)).views == 3
    with pytest.raises(ConfigError, match=r"env\.camera\.extra_azimuths\.0"):
        load_config(overrides={"env.camera.extra_azimuths": [400]})
    with pytest.raises(ConfigError, match=r"env\.camera\.extra_azimuths"):
        load_config(overrides={"env.camera.extra_azimuths": [0, 60, 120, 180]})  # at most 3 more


@pytest.mark.parametrize("name", ["reach", "reach_obstacle"])
def test_each_view_is_the_one_view_render_of_its_camera(name: str) -> None:
    two = make(EnvConfig(name=name, **TWO))
    one = make(EnvConfig(name=name))
    turned = make(EnvConfig(name=name, camera={"azimuth": 330.0}))
    try:
        obs, _ = two.reset(seed=5)
        assert obs["image"].shape == (64, 64, 6) and two.observation_space["image"].contains(obs["image"])
        assert two.renders == 2  # every view is a render
        one.reset(seed=5)
        turned.reset(seed=5)
        np.testing.assert_array_equal(obs["image"][..., :3], one.render())
        np.testing.assert_array_equal(obs["image"][..., 3:], turned.render())
        assert (
            np.abs(obs["image"][..., :3].astype(int) - obs["image"][..., 3:]).mean() > 5
        )  # two views differ
        g = two.goal + 0.05
        img = two.render_with_goal(g)
        assert img.shape == (64, 64, 6) and two.renders == 4
    finally:
        for e in (two, one, turned):
            e.close()


def test_goal_pixels_sum_over_the_views() -> None:
    """A two-view env's goal pixel counts are the sum of the two one-view cameras' counts (a second
    view from the same place counts every pixel twice, not once)."""
    az = CameraConfig().azimuth
    two = make(EnvConfig(name="reach", **TWO))
    same = make(EnvConfig(name="reach", camera={"extra_azimuths": [az]}))
    one = make(EnvConfig(name="reach"))
    turned = make(EnvConfig(name="reach", camera={"azimuth": 330.0}))
    envs = (two, same, one, turned)
    try:
        seen = 0
        for seed in range(6):
            for e in envs:
                e.reset(seed=seed)
            a, d, b, c = (goal_pixels(e) for e in envs)
            assert a == (b[0] + c[0], b[1] + c[1]) and d == (2 * b[0], 2 * b[1]), seed
            seen += min(b[1], c[1]) > 0
        assert seen >= 3  # the sphere shows in both views on most resets: the sums are not trivial
    finally:
        for e in envs:
            e.close()


def test_tile_views_puts_views_side_by_side() -> None:
    a = np.zeros((4, 5, 3), np.uint8)
    b = np.full((4, 5, 3), 7, np.uint8)
    tiled = tile_views(np.concatenate([a, b], axis=-1))
    assert tiled.shape == (4, 10, 3)
    np.testing.assert_array_equal(tiled[:, :5], a)
    np.testing.assert_array_equal(tiled[:, 5:], b)
    assert tile_views(a) is a
    assert tile_views(np.zeros((2, 4, 5, 6))).shape == (2, 4, 10, 3)
    with pytest.raises(ValueError, match="3 channels per view"):
        tile_views(np.zeros((4, 5, 4)))
    up = upscale(np.concatenate([a, b], axis=-1))
    assert up.shape == (4 * UPSCALE, 10 * UPSCALE, 3)


def test_two_view_auto_encoder_learns_saves_and_draws_both_views(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    ds = collect_random(EnvConfig(max_steps=20, **TWO), episodes=10, seed=3, goal_resamples=1)
    frames, states = ds.perception_frames()
    one = collect_random(EnvConfig(max_steps=20), episodes=10, seed=3, goal_resamples=1)
    assert frames.shape[1:] == (64, 64, 6) and ds.renders == 2 * one.renders  # each view counts
    np.testing.assert_array_equal(frames[..., :3], one.perception_frames()[0])
    cfg = PerceptionConfig(epochs=15, batch_size=32, val_fraction=0.2, channels=(8, 16, 16, 32), hidden=64)
    sink = MemorySink()
    groups = np.concatenate([ds.episode, ds.episode])
    model, report = train_perception(frames, states, cfg, sink, seed=0, groups=groups, out_dir=tmp_path)
    assert model.channels == 6
    # it learnt: the held-out gripper within 3 cm per axis (measured 1.3-2.0 cm; predicting the
    # training mean is off by 4.3-5.3 cm on these frames)
    assert max(report["err_m"][k] for k in ("x", "y", "z")) < 0.03, report["err_m"]
    z = model.encode(frames[:5])
    assert model.decode(z).shape == (5, 64, 64, 6)
    loaded = PerceptionModel.load(sink.artifacts[ARTIFACT_MODEL])
    assert loaded.channels == 6
    np.testing.assert_allclose(loaded.encode(frames[:5]), z, atol=1e-5)
    with pytest.raises(ValueError, match=r"encode: images must be \(B, 64, 64, 6\)"):
        model.encode(frames[:2, ..., :3])
    # the grid shows input | reconstruction with both views side by side in each
    grid = Image.open(sink.artifacts[ARTIFACT_RECONSTRUCTIONS])
    assert grid.width == 3 * (128 + 2 + 128)  # scale 3 × (two views | gap | two views)
    # fine-tuning refuses frames of another view count
    with pytest.raises(ValueError, match="image channels"):
        train_perception(frames[..., :3], states, cfg, seed=0, init=model, epochs=1)
