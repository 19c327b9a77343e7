"""How well the camera sees the goal: pixels of the goal sphere, with and without the arm in front.

Used by the camera test and ``april bench envs``: an unoccluded goal must cover ≥ 4 pixels at 64×64.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import mujoco
import numpy as np

from april.envs.reach import ReachEnv

PIXEL_DELTA = 12  # a pixel belongs to the goal when drawing the sphere changes it by more than this


@contextmanager
def _alpha(model: mujoco.MjModel, kind: str, ids: list[int], alpha: float) -> Iterator[None]:
    rgba = model.site_rgba if kind == "site" else model.geom_rgba
    saved = rgba[ids, 3].copy()
    rgba[ids, 3] = alpha
    try:
        yield
    finally:
        rgba[ids, 3] = saved


def goal_pixels(env: ReachEnv) -> tuple[int, int]:
    """(visible, unoccluded) pixel counts of the goal sphere in the current state's image.

    ``unoccluded`` renders with the robot's geoms hidden, so it is the sphere's own size on screen;
    ``visible`` is what the observation actually shows. With several views
    (``env.camera.extra_azimuths``) both are summed over the views.
    """
    m = env.model
    target = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "target0")]
    robot = [
        g
        for g in range(m.ngeom)
        if mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g])
        and mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]).startswith("robot0:")
    ]

    def count() -> int:
        with_goal = env.render().astype(np.int16)
        with _alpha(m, "site", target, 0.0):
            without = env.render().astype(np.int16)
        diff = np.abs(with_goal - without)
        per_view = diff.reshape(*diff.shape[:-1], -1, 3).max(axis=-1)  # H × W × views
        return int((per_view > PIXEL_DELTA).sum())

    visible = count()
    with _alpha(m, "geom", robot, 0.0):
        unoccluded = count()
    return visible, unoccluded


def camera_report(env: ReachEnv, resets: int = 100) -> dict[str, float]:
    """Goal visibility over ``resets`` seeded resets (seeds 0, 1, ...): the camera's figures of merit.

    ``occluded_fraction`` counts resets where the arm or the table hides more than half the sphere.
    """
    vis, unocc = np.zeros(resets), np.zeros(resets)
    for seed in range(resets):
        env.reset(seed=seed)
        vis[seed], unocc[seed] = goal_pixels(env)
    return {
        "resets": resets,
        "goal_px_unoccluded_min": int(unocc.min()),
        "goal_px_unoccluded_mean": float(unocc.mean()),
        "occluded_fraction": float(np.mean(vis < 0.5 * unocc)),
    }
