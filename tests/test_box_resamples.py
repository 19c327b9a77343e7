"""Issue 33's data-side try: ``explore.box_resamples``, frames of the same step with only the box re-placed.

On `reach_obstacle` each of the k box re-renders of a step shows the box (:func:`april.decoder_checks.box_mask`)
somewhere else than the step's own frame, keeps the step's s̄ (the box is not in s̄), and leaves every other
frame and label of the collection as it was; k = 0 is the collection without the option, and `reach` (no box)
gets none.
"""

from __future__ import annotations

import numpy as np

from april.config import EnvConfig, ExploreConfig, load_config
from april.decoder_checks import box_mask, centroid
from april.envs.dataset import Dataset, collect_random, explore_options, reuse_explore

K, GOALS = 3, 2
CFG = EnvConfig(name="reach_obstacle", max_steps=6)  # 64 px: the 3.5 cm box is ~26 pixels
KW = {"episodes": 2, "seed": 7, "goal_resamples": GOALS, "obstacle_resample": True}


def _per_step(ds: Dataset, k: int) -> tuple[np.ndarray, np.ndarray]:
    """extra_images / extra_states as (N, goal + box re-renders, ...)."""
    n, per = len(ds), GOALS + k
    return ds.extra_images.reshape(n, per, *ds.extra_images.shape[1:]), ds.extra_states.reshape(n, per, 6)


def test_box_re_renders_move_the_box_and_keep_the_labels(tmp_path):
    base = collect_random(CFG, **KW)
    more = collect_random(CFG, **KW, box_resamples=K)
    assert more.box_resamples == K and base.box_resamples == 0 and more.resamples_per_step == GOALS + K
    assert more.renders == base.renders + K * len(base)  # each box re-render is simulator time
    # The episodes and the goal re-renders are untouched (the box re-renders draw from their own generator).
    for name in ("images", "states", "actions", "next_states", "qpos", "episode"):
        np.testing.assert_array_equal(getattr(more, name), getattr(base, name), err_msg=name)
    imgs, sts = _per_step(more, K)
    base_imgs, base_sts = _per_step(base, 0)
    np.testing.assert_array_equal(imgs[:, :GOALS], base_imgs)
    np.testing.assert_array_equal(sts[:, :GOALS], base_sts)
    # The box re-renders: the step's s̄ exactly, the box drawn elsewhere.
    box_imgs = imgs[:, GOALS:]
    np.testing.assert_array_equal(sts[:, GOALS:], np.repeat(more.states[:, None], K, axis=1))
    orig_mask, box_masks = box_mask(more.images), box_mask(box_imgs)
    shown0, shown = orig_mask.sum(axis=(1, 2)) > 5, box_masks.sum(axis=(2, 3)) > 5
    assert shown0.mean() > 0.8 and shown.mean() > 0.8  # the box is seldom hidden by the arm
    moved = []
    for t in range(len(more)):
        c0 = centroid(orig_mask[t])
        for j in range(K):
            if shown0[t] and shown[t, j]:
                moved.append(float(np.linalg.norm(centroid(box_masks[t, j]) - c0)))
    moved = np.asarray(moved)
    assert (moved > 2.0).mean() > 0.8, moved  # pixels: the box is somewhere else, not redrawn in place
    # ...and at k different places, not one: the re-renders of a step differ from each other.
    spread = [
        np.ptp([centroid(box_masks[t, j]) for j in range(K) if shown[t, j]], axis=0).max()
        for t in range(len(more))
        if shown[t].sum() > 1
    ]
    assert np.median(spread) > 2.0
    # Outside the two boxes the frame is the step's own (same arm, same goal).
    for t in range(len(more)):
        for j in range(K):
            off_box = ~(orig_mask[t] | box_masks[t, j])
            diff = np.abs(box_imgs[t, j].astype(int) - more.images[t]).max(axis=-1)
            assert np.mean(diff[off_box] > 40) < 0.02
    back = Dataset.load(more.save(tmp_path / "more.npz"))
    assert back.box_resamples == K and back.resamples_per_step == GOALS + K
    first = back.first_episodes(1)
    assert len(first.extra_images) == len(first) * (GOALS + K)
    np.testing.assert_array_equal(first.extra_images, more.extra_images[: len(first.extra_images)])


def test_no_box_resamples_is_the_collection_without_the_option(tmp_path):
    assert ExploreConfig().box_resamples == 0 and explore_options(ExploreConfig())["box_resamples"] == 0
    plain = collect_random(CFG, **KW)
    zero = collect_random(CFG, **KW, box_resamples=0)
    for name in ("images", "extra_images", "extra_states", "states", "actions", "qpos"):
        np.testing.assert_array_equal(getattr(zero, name), getattr(plain, name), err_msg=name)
    assert zero.renders == plain.renders and zero.resamples_per_step == GOALS
    free = collect_random(EnvConfig(max_steps=4), episodes=1, seed=0, goal_resamples=1, box_resamples=K)
    assert free.box_resamples == 0 and free.resamples_per_step == 1  # `reach`: no box, no re-render
    # A file written before the option (no box_resamples key) reads back as 0.
    path = plain.save(tmp_path / "plain.npz")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files if k != "box_resamples"}
    np.savez_compressed(tmp_path / "old.npz", **arrays)
    assert Dataset.load(tmp_path / "old.npz").box_resamples == 0


def test_run_folder_data_reused_only_with_the_same_box_resamples(tmp_path):
    ov = [
        "env.name=reach_obstacle",
        "env.max_steps=4",
        "env.image_size=32",
        "explore.episodes=1",
        "explore.perception_episodes=1",
        "explore.goal_resamples=1",
        "input=perceived",
        "perception.n=8",
    ]
    cfg = load_config(overrides=[*ov, "explore.box_resamples=2"])
    env_cfg = cfg.env.model_copy(update={"render": True})
    ds = collect_random(env_cfg, cfg.explore_total, seed=0, **explore_options(cfg.explore))
    path = ds.save(tmp_path / "explore.npz")
    assert reuse_explore(path, cfg) is not None
    for other in ("explore.box_resamples=0", "explore.box_resamples=1"):
        assert reuse_explore(path, load_config(overrides=[*ov, other])) is None, other
