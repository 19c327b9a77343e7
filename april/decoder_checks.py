"""Does the decoder draw what its latent holds? The goal sphere's pixels in inputs and reconstructions.

The goal is the scene's only red object (site rgba (1, 0, 0)): a pixel is *goal-coloured* when its red
channel exceeds both others by more than ``RED_MARGIN`` (on renders: every goal pixel the arm does
not hide, and nothing else; tested). The same rule reads inputs and reconstructions, so

- :func:`goal_pixel_recall`: the share of the inputs' goal pixels the reconstructions also draw;
- :func:`goal_sweep_corr`: for latents of real frames, each goal dim swept over its training range,
  the correlation between the swept value and the decoded sphere's centroid along the image
  direction that world axis takes (measured on renders, :func:`goal_image_directions`); a latent
  whose decodes show no sphere scores 0;
- :func:`far_goal_px`: red drawn away from the input's sphere (more than 3 pixels off), a frame;
- :func:`arm_l1`: the reconstruction L1 on the pixels that differ from the mean image and are not
  goal-coloured (the arm, the box): what a goal-weighted loss must not make worse.

Used by ``april bench perception`` (``goal_pixel_recall``, ``goal_sweep_corr``, ``arm_l1_ratio``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

RED_MARGIN = 60  # grey levels
# A box-coloured pixel (the `reach_obstacle` box, rgba (0.1, 0.3, 0.9)): blue at least BOX_BLUE_RATIO times
# both other channels and at least BOX_BLUE_MIN grey levels. The arm's light-blue wrist (about (55, 200, 255))
# fails the ratio; on 40 renders this rule finds 81% of the pixels MuJoCo's segmentation gives the box (the
# others are mixed edge pixels) and no pixel elsewhere, on `reach` none at all (tests/test_box_mask.py).
BOX_BLUE_RATIO = 1.8
BOX_BLUE_MIN = 40
ARM_DELTA = 25  # grey levels from the mean image: a moving thing's pixel
GOAL_DIMS = (3, 4, 5)


def goal_mask(images: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 → (..., H, W) bool: goal-coloured pixels."""
    x = np.asarray(images).astype(np.int16)
    return (x[..., 0] - np.maximum(x[..., 1], x[..., 2])) > RED_MARGIN


def box_mask(images: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 → (..., H, W) bool: box-coloured pixels (``BOX_BLUE_RATIO``)."""
    x = np.asarray(images).astype(np.float32)
    b = x[..., 2]
    return (b >= BOX_BLUE_RATIO * np.maximum(x[..., 0], x[..., 1])) & (b >= BOX_BLUE_MIN)


def box_pixel_recall(inputs: np.ndarray, recons: np.ndarray) -> float:
    """Share of the inputs' box-coloured pixels that the reconstructions draw box-coloured too."""
    m_in, m_out = box_mask(inputs), box_mask(recons)
    n = int(m_in.sum())
    return float((m_in & m_out).sum() / n) if n else float("nan")


def goal_pixel_recall(inputs: np.ndarray, recons: np.ndarray) -> float:
    """Share of the inputs' goal-coloured pixels that the reconstructions draw goal-coloured too."""
    m_in, m_out = goal_mask(inputs), goal_mask(recons)
    n = int(m_in.sum())
    return float((m_in & m_out).sum() / n) if n else float("nan")


NEAR_PX = 3  # a drawn goal pixel within this many pixels of one of the input's is the sphere, drawn larger


def near_goal(inputs: np.ndarray, near: int = NEAR_PX) -> np.ndarray:
    """(N, H, W) bool: the pixels within ``near`` of a goal-coloured pixel of their input."""
    from scipy.ndimage import binary_dilation

    return np.stack([binary_dilation(m, iterations=near) if m.any() else m for m in goal_mask(inputs)])


def far_goal_px(inputs: np.ndarray, recons: np.ndarray, near: int = NEAR_PX) -> float:
    """Goal-coloured pixels a frame that the reconstructions draw farther than ``near`` pixels from
    every goal pixel of their input: red drawn elsewhere, or where the goal is hidden."""
    return float((goal_mask(recons) & ~near_goal(inputs, near)).sum() / max(1, len(inputs)))


def arm_l1(inputs: np.ndarray, recons: np.ndarray, mean_image: np.ndarray) -> float:
    """Mean |o − ô| (grey levels / 255) over the pixels of moving things other than the goal."""
    x, xh = np.asarray(inputs).astype(np.float64), np.asarray(recons).astype(np.float64)
    moving = np.abs(x - np.asarray(mean_image, dtype=np.float64)).max(axis=-1) > ARM_DELTA
    mask = moving & ~goal_mask(inputs)
    if not mask.any():
        return float("nan")
    return float(np.abs(x - xh)[mask].mean() / 255.0)


def centroid(mask: np.ndarray) -> np.ndarray | None:
    """(col, row) mean of a (H, W) mask's pixels, None when it has none."""
    rows, cols = np.nonzero(mask)
    return None if len(rows) == 0 else np.array([cols.mean(), rows.mean()])


def goal_image_directions(env: Any, offset: float = 0.1) -> dict[int, np.ndarray]:
    """Per goal dim (3, 4, 5), the unit image direction (col, row) the sphere moves along when the
    goal moves along that world axis, from two renders of the arm at rest with the goal at ± offset."""
    import mujoco

    env.reset(seed=0)
    centre = env.initial_gripper_pos.copy()
    m = env.model
    robot = [g for g in range(m.ngeom)
             if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]) or "").startswith("robot0:")]  # fmt: skip
    saved = m.geom_rgba[robot, 3].copy()
    m.geom_rgba[robot, 3] = 0.0  # the arm hidden: the sphere's own position on screen
    out = {}
    try:
        ends = {}
        for d in GOAL_DIMS:
            step = np.zeros(3)
            step[d - 3] = offset
            ends[d] = [
                centroid(goal_mask(env.render_with_goal(centre + sign * step)[..., :3])) for sign in (-1, 1)
            ]
    finally:
        m.geom_rgba[robot, 3] = saved
    for d in GOAL_DIMS:
        lo, hi = ends[d]
        if lo is None or hi is None:
            raise ValueError(f"goal dim {d}: the sphere is not in view at ±{offset} m from the start")
        v = hi - lo
        out[d] = v / max(float(np.linalg.norm(v)), 1e-9)
    return out


def goal_sweep_corr(
    model: Any, latents: np.ndarray, directions: dict[int, np.ndarray], steps: int = 9, *, drawn: bool = True
) -> float:
    """Mean over goal dims and latents of corr(swept value, decoded centroid · image direction);
    ``drawn=False`` decodes with the fit's own decoder instead of its drawing one."""
    if model.m < 6:
        return float("nan")
    scores = []
    for z in np.asarray(latents):
        for d in GOAL_DIMS:
            lo, hi = model.semantic_range[d]
            values = np.linspace(lo, hi, steps)
            sweep = np.repeat(z[None], steps, axis=0)
            sweep[:, d] = values
            imgs = model.decode(sweep, drawn=drawn)[..., :3]
            pts = [centroid(goal_mask(img)) for img in imgs]
            keep = [i for i, p in enumerate(pts) if p is not None]
            if len(keep) < 3:
                scores.append(0.0)
                continue
            proj = np.array([pts[i] @ directions[d] for i in keep])
            v = values[keep]
            if proj.std() == 0:
                scores.append(0.0)
                continue
            scores.append(float(np.corrcoef(v, proj)[0, 1]))
    return float(np.mean(scores)) if scores else float("nan")
