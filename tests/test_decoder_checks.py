"""The goal-pixel rule and the weighted reconstruction loss (issue 26's measures)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from april.config import EnvConfig
from april.decoder_checks import (
    arm_l1,
    centroid,
    far_goal_px,
    goal_image_directions,
    goal_mask,
    goal_pixel_recall,
)
from april.envs import make
from april.envs.visibility import goal_pixels
from april.perception import pixel_weights, vp_losses


def test_the_goal_colour_rule_finds_the_sphere_and_nothing_else():
    env = make(EnvConfig())
    try:
        for seed in range(4):
            obs, _ = env.reset(seed=50_000 + seed)
            visible, _ = goal_pixels(env)
            mask = goal_mask(obs["image"])
            assert abs(int(mask.sum()) - visible) <= max(2, visible // 2)  # the sphere's own pixels
            saved = env.model.site_rgba[:, 3].copy()
            env.model.site_rgba[:, 3] = 0.0  # no goal sphere: no goal-coloured pixel anywhere
            assert not goal_mask(env.render()).any()
            env.model.site_rgba[:, 3] = saved
        dirs = goal_image_directions(env)
        assert all(abs(np.linalg.norm(v) - 1) < 1e-9 for v in dirs.values())
        # moving the goal along x and along y moves the sphere in different image directions
        assert abs(float(dirs[3] @ dirs[4])) < 0.95
    finally:
        env.close()


def test_recall_centroid_and_arm_error_on_known_images():
    img = np.full((2, 8, 8, 3), 128, np.uint8)
    img[:, 2:4, 5:7] = (250, 10, 10)  # a 4-pixel red blob
    half = img.copy()
    half[:, 2:4, 6] = 128  # the reconstruction draws half of it
    assert goal_pixel_recall(img, half) == pytest.approx(0.5)
    assert goal_pixel_recall(img, img) == 1.0
    assert np.allclose(centroid(goal_mask(img[0])), [5.5, 2.5])
    assert centroid(goal_mask(half[0] * 0)) is None
    mean = np.full((8, 8, 3), 128, np.uint8)
    arm = img.copy()
    arm[:, 6:8, 0:2] = 0  # a dark moving thing, reconstructed 51 grey levels off
    recon = arm.copy()
    recon[:, 6:8, 0:2] = 51
    assert arm_l1(arm, recon, mean) == pytest.approx(51 / 255)  # the goal's pixels are not counted


def test_weighted_l1_weighs_moving_pixels_and_keeps_the_plain_mean_at_zero():
    mean = torch.full((3, 4, 4), 0.5)
    x = mean.expand(2, 3, 4, 4).clone()
    x[:, :, 0, 0] = 1.0  # one moving pixel
    assert pixel_weights(x, mean, 0.0) is None
    w = pixel_weights(x, mean, 9.0)
    assert w.shape == (2, 3, 4, 4) and float(w[0, 0, 0, 0]) == 10.0 and float(w[0, 2, 1, 1]) == 1.0
    red = x.clone()
    red[:, :, 1, 1] = torch.tensor([1.0, 0.0, 0.0])[:, None].expand(3, 2).T  # a goal-coloured pixel
    g = pixel_weights(red, mean, 0.0, 100.0)
    assert float(g[0, 1, 1, 1]) == 101.0 and float(g[0, 0, 0, 0]) == 1.0  # white is not goal-coloured
    two = pixel_weights(torch.cat([red, x], dim=1), torch.cat([mean, mean]), 0.0, 100.0)
    assert float(two[0, 0, 1, 1]) == 101.0 and float(two[0, 4, 1, 1]) == 1.0  # each view on its own
    x_hat = mean.expand(2, 3, 4, 4).clone()  # misses the moving pixel only
    z, s = torch.zeros(2, 6), torch.zeros(2, 6)
    _, plain, _ = vp_losses(x, x_hat, z, s, 6, 1.0)
    _, weighted, _ = vp_losses(x, x_hat, z, s, 6, 1.0, weight=w)
    assert float(plain) == pytest.approx(0.5 / 16)
    assert float(weighted) == pytest.approx(0.5 * 10 / (10 + 15))  # weighted mean: 10 of 25 weight
    _, exact, _ = vp_losses(x, x, z, s, 6, 1.0, weight=w)
    assert float(exact) == 0.0


def test_far_goal_pixels_count_red_away_from_the_inputs_sphere_only():
    """A sphere drawn a pixel larger is not "elsewhere"; red 10 pixels off, or in a frame whose input
    shows no goal, is — per frame."""
    inputs = np.zeros((2, 32, 32, 3), np.uint8)
    inputs[0, 10:12, 10:12, 0] = 255  # frame 0 shows a 2×2 sphere; frame 1 none
    recons = np.zeros_like(inputs)
    recons[0, 9:13, 9:13, 0] = 255  # drawn larger: 16 red pixels, all within 3 of the input's
    assert far_goal_px(inputs, recons) == 0.0
    recons[0, 25, 25, 0] = 255  # one far off in frame 0
    recons[1, 5:7, 5, 0] = 255  # two where the input has no goal
    assert far_goal_px(inputs, recons) == pytest.approx(3 / 2)
