"""Issue 33: the box's pixels, as the loss weighs them and the bench counts them, against the simulator.

The colour rule (:func:`april.decoder_checks.box_mask`, and the same rule in torch inside
:func:`april.perception.pixel_weights`) is checked against MuJoCo's own segmentation rendering of the same
frames (per pixel the geom id; the box's geom is ``obstacle0``), on frames whose box the env placed where
``info["obstacle"]`` says, and one with the box moved to a known spot.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from april.config import EnvConfig, PerceptionConfig
from april.decoder_checks import box_mask, box_pixel_recall
from april.envs import make
from april.perception import pixel_weights, to_tensor, vp_losses


def _segmented_box(env) -> np.ndarray:
    """(64, 64) share of each pixel that MuJoCo's segmentation gives the box (rendered at 2×, as the
    supersampled RGB frame is)."""
    size = env.cfg.image_size
    r = mujoco.Renderer(env.model, 2 * size, 2 * size)
    try:
        r.enable_segmentation_rendering()
        r.update_scene(env.data, camera=env._renderers[0].camera)
        seg = r.render()
    finally:
        r.close()
    geom = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "obstacle0")
    box = (seg[..., 0] == geom) & (seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM))
    return box.reshape(size, 2, size, 2).mean(axis=(1, 3))


@pytest.fixture(scope="module")
def obstacle_env():
    env = make(EnvConfig(name="reach_obstacle"))
    yield env
    env.close()


def test_the_box_colour_rule_finds_the_box_segmentation_gives_and_nothing_else(obstacle_env) -> None:
    env = obstacle_env
    found = whole = stray = 0
    for i in range(8):
        obs, info = env.reset(seed=700 + i)
        assert not info["obstacle"]["parked"]
        share = _segmented_box(env)
        mask = box_mask(obs["image"])
        found += int((mask & (share >= 0.5)).sum())
        whole += int((share >= 0.5).sum())
        stray += int((mask & (share == 0)).sum())
    assert whole > 8 * 15  # the box is in view: tens of pixels a frame
    assert found / whole >= 0.7, (found, whole)  # the rest: edge pixels mixed with what lies behind
    assert stray == 0  # the arm's light-blue wrist and everything else fail the rule


def test_a_box_moved_to_a_known_place_moves_its_mask_there(obstacle_env) -> None:
    env = obstacle_env
    env.reset(seed=0)
    body = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, "obstacle0")
    centres = []
    for dy in (-0.08, 0.08):  # along y: across the image (april.bench.box measures the direction)
        env.model.body_pos[body] = env.initial_gripper_pos + [0.1, dy, -0.05]
        img = env.render()
        share = _segmented_box(env)
        mask = box_mask(img)
        assert mask.sum() >= 15
        assert (mask & (share >= 0.5)).sum() >= 0.7 * (share >= 0.5).sum()
        assert not (mask & (share == 0)).any()
        centres.append(np.argwhere(mask).mean(axis=0))
    assert np.linalg.norm(centres[1] - centres[0]) > 5  # pixels: the mask followed the box


def test_reach_frames_have_no_box_pixels_and_keep_eq_9s_plain_mean() -> None:
    env = make(EnvConfig())
    try:
        frames = np.stack([env.reset(seed=900 + i)[0]["image"] for i in range(5)])
    finally:
        env.close()
    assert not box_mask(frames).any()
    x = to_tensor(frames)
    assert pixel_weights(x, x.mean(dim=0), 0.0, 0.0, None, box_strength=100.0) is None


def test_box_pixels_weigh_one_plus_box_weight_in_l_r(obstacle_env) -> None:
    obs, _ = obstacle_env.reset(seed=701)
    x = to_tensor(obs["image"][None])
    mask = torch.from_numpy(box_mask(obs["image"]))
    w = pixel_weights(x, x[0], 0.0, 0.0, x, box_strength=100.0)
    assert w is not None
    np.testing.assert_allclose(w[0, :, mask].numpy(), 101.0)
    np.testing.assert_allclose(w[0, :, ~mask].numpy(), 1.0)
    # L_r is the weighted mean: an error on box pixels alone costs 101× what it costs unweighted
    x_hat = x.clone()
    x_hat[0, :, mask] = 1.0 - x[0, :, mask]
    _, plain, _ = vp_losses(x, x_hat, x.new_zeros(1, 6), x.new_zeros(1, 6), 0, 0.0)
    _, weighted, _ = vp_losses(x, x_hat, x.new_zeros(1, 6), x.new_zeros(1, 6), 0, 0.0, weight=w)
    n, k = mask.numel(), int(mask.sum())
    assert float(weighted) == pytest.approx(float(plain) * n / k * 101 * k / (n + 100 * k), rel=1e-4)
    assert box_pixel_recall(obs["image"][None], obs["image"][None]) == 1.0


def test_a_reach_fit_with_box_weight_is_the_plain_fit_to_the_bit() -> None:
    """``perception.box_weight`` acts only on batches whose inputs show a box: on `reach` a seeded (8,6) fit
    with it is, weight for weight, the fit without (so making it the default leaves `reach` untouched)."""
    from april.envs.dataset import collect_random
    from april.perception import train_perception
    from april.variants import perception_groups

    ds = collect_random(EnvConfig(max_steps=8), 2, seed=5, goal_resamples=1)
    images, states = ds.perception_frames()
    fits = []
    for w in (0.0, 100.0):
        cfg = PerceptionConfig(n=8, m=6, epochs=1, batch_size=16, box_weight=w, draw_epochs=1)
        model, _ = train_perception(images, states, cfg, seed=0, groups=perception_groups(ds))
        fits.append(model)
    for net in ("net", "drawer"):
        a, b = (getattr(m, net).state_dict() for m in fits)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), net
