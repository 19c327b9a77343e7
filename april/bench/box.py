"""Do the free dims hold the box? (issue 33) Figures of one (n > m) auto-encoder on `reach_obstacle`.

Measured on the validation resets (:data:`april.splits.VALIDATION_SEED`; nothing here touches the
test split), for a model fitted on exploration data:

- ``box_probe_r2``: the mean over the box centre's x and y of the leave-one-out R² of a linear probe
  (:func:`april.perception.probe_r2`) from the **free dims alone** (m:n) of the first frame's encoding
  (what ``perception.hold_free`` gives the policy) over the resets; ``box_probe_r2_xyz`` per axis and
  ``box_probe_r2_state``: the exact s̄'s, the baseline (what gripper and goal tell of the box);
  ``box_probe_r2_all``: the same probe from all n dims (does the box sit in the semantic dims instead?);
- ``box_pixel_recall``: the share of the input's box-coloured pixels
  (:func:`april.decoder_checks.box_mask`, one rule for inputs and reconstructions) that the decode
  (the drawing decoder, what the viewer shows) draws box-coloured, on the frames along the scripted
  oracle's paths; ``box_pixel_recall_own``: the fit's own decoder; ``false_box_px``: box-coloured
  pixels a frame drawn where the input has none;
- ``box_sweep_corr``: as ``goal_sweep_corr``, for the free dim the probe names for each of box x and
  y (the one whose own probe R² is highest): that dim swept over ±2 std of its training spread from
  the encodings of real first frames, the correlation between the swept value (signed by the probe's
  slope) and the decoded box's centroid along the image direction that world axis takes
  (:func:`box_image_directions`); a latent whose decodes show no box scores 0;
- ``goal_err_cm`` / ``gripper_err_cm``: the encoder's mean absolute error over the three axes on the
  oracle-path frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from april.config import EnvConfig
from april.decoder_checks import box_mask, box_pixel_recall, centroid
from april.envs import make
from april.perception import PerceptionModel, evaluate_perception, probe_r2
from april.splits import VALIDATION_SEED

BOX_TARGETS = {"box_probe_r2": 0.8, "box_pixel_recall": 0.6}
BOX_AXES = ("x", "y")  # the axes box_probe_r2 and box_sweep_corr average over (z: reported alone)
SWEEP_STD = 2.0
SWEEP_STEPS = 9


@dataclass
class BoxFrames:
    """Validation frames with their box: first frames of ``resets`` resets, oracle-path frames of some."""

    first: np.ndarray  # (R, H, W, C) uint8
    boxes: np.ndarray  # (R, 3) box centre, metres
    states: np.ndarray  # (R, 6) s̄
    path: np.ndarray  # (P, H, W, C) frames along the oracle's paths
    path_states: np.ndarray  # (P, 6)
    directions: dict[int, np.ndarray]  # box axis (0: x, 1: y) → unit image direction (col, row)


def box_frames(env_cfg: EnvConfig, resets: int, path_resets: int, seed: int = VALIDATION_SEED) -> BoxFrames:
    """The validation frames :func:`measure_box` reads (module doc); ``env_cfg`` must have the box."""
    from april.envs.policies import oracle_action

    env = make(env_cfg)
    if not env.has_obstacle:
        env.close()
        raise ValueError(f"box_frames: env {env_cfg.name.value!r} has no box")
    first, boxes, states, path, path_states = [], [], [], [], []
    try:
        for i in range(resets):
            obs, info = env.reset(seed=seed + i)
            first.append(obs["image"])
            boxes.append(info["obstacle"]["pos"])
            states.append(obs["state"])
            if i >= path_resets:
                continue
            done = False
            while not done:
                path.append(obs["image"])
                path_states.append(obs["state"])
                obs, _, term, trunc, _ = env.step(oracle_action(obs["state"]))
                done = term or trunc
        directions = box_image_directions(env)
    finally:
        env.close()
    return BoxFrames(
        np.stack(first),
        np.asarray(boxes),
        np.asarray(states),
        np.stack(path),
        np.asarray(path_states),
        directions,
    )


def box_image_directions(env: Any, offset: float = 0.08) -> dict[int, np.ndarray]:
    """Per box axis (0: x, 1: y), the unit image direction (col, row) the box moves along when its centre
    moves along that world axis: two renders with the arm hidden, the box at ± ``offset`` from the start."""
    env.reset(seed=0)
    m = env.model
    body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "obstacle0")
    robot = [g for g in range(m.ngeom)
             if (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, m.geom_bodyid[g]) or "").startswith("robot0:")]  # fmt: skip
    saved_rgba, saved_pos = m.geom_rgba[robot, 3].copy(), m.body_pos[body].copy()
    m.geom_rgba[robot, 3] = 0.0
    out: dict[int, np.ndarray] = {}
    try:
        for axis in range(len(BOX_AXES)):
            ends = []
            for sign in (-1.0, 1.0):
                pos = env.initial_gripper_pos.copy()
                pos[axis] += sign * offset
                m.body_pos[body] = pos
                ends.append(centroid(box_mask(env.render()[..., :3])))
            if ends[0] is None or ends[1] is None:
                raise ValueError(f"box axis {axis}: the box is not in view at ±{offset} m from the start")
            v = ends[1] - ends[0]
            out[axis] = v / max(float(np.linalg.norm(v)), 1e-9)
    finally:
        m.geom_rgba[robot, 3] = saved_rgba
        m.body_pos[body] = saved_pos
        mujoco.mj_forward(m, env.data)
    return out


def named_dims(free: np.ndarray, boxes: np.ndarray) -> list[tuple[int, float, float]]:
    """Per box axis in :data:`BOX_AXES`, (free dim index, its own probe R², slope sign): the dim whose
    one-dim probe holds that axis best."""
    out = []
    for axis in range(len(BOX_AXES)):
        r2 = [float(probe_r2(free[:, [d]], boxes[:, axis])[0]) for d in range(free.shape[1])]
        d = int(np.argmax(r2))
        slope = np.polyfit(free[:, d], boxes[:, axis], 1)[0]
        out.append((d, r2[d], 1.0 if slope >= 0 else -1.0))
    return out


def box_sweep_corr(model: PerceptionModel, latents: np.ndarray, frames: BoxFrames, dims: list) -> float:
    """Mean over the named dims and ``latents`` of corr(swept value · sign, decoded box centroid ·
    image direction) (module doc)."""
    scores = []
    for axis, (d, _, sign) in enumerate(dims):
        dim = model.m + d
        mu, sd = float(model.latent_mean[dim]), max(float(model.latent_std[dim]), 1e-6)
        values = np.linspace(mu - SWEEP_STD * sd, mu + SWEEP_STD * sd, SWEEP_STEPS)
        for z in np.asarray(latents):
            sweep = np.repeat(z[None], SWEEP_STEPS, axis=0)
            sweep[:, dim] = values
            pts = [centroid(box_mask(img[..., :3])) for img in model.decode(sweep)]
            keep = [i for i, p in enumerate(pts) if p is not None]
            proj = np.array([pts[i] @ frames.directions[axis] for i in keep])
            if len(keep) < 3 or proj.std() == 0:
                scores.append(0.0)
                continue
            scores.append(float(np.corrcoef(sign * values[keep], proj)[0, 1]))
    return float(np.mean(scores)) if scores else float("nan")


def _cm(err: dict[str, float], axes: tuple[str, ...]) -> float:
    """The mean error over ``axes`` in cm; NaN where the model has no such semantic dims (m = 0)."""
    got = [err[a] for a in axes if a in err]
    return 100 * float(np.mean(got)) if len(got) == len(axes) else float("nan")


def measure_box(model: PerceptionModel, frames: BoxFrames, sweeps: int = 10) -> dict[str, Any]:
    """The module doc's figures of ``model`` (n > m) on ``frames``."""
    if model.n <= model.m:
        raise ValueError(f"measure_box: the model has no free dims (n = {model.n}, m = {model.m})")
    z = model.encode(frames.first)
    free = z[:, model.m :]
    r2 = probe_r2(free, frames.boxes)
    dims = named_dims(free, frames.boxes)
    pick = np.linspace(0, len(z) - 1, min(sweeps, len(z))).astype(int)
    recon = model.decode(model.encode(frames.path))
    own = model.decode(model.encode(frames.path), drawn=False)
    err = evaluate_perception(model, frames.path, frames.path_states)
    inputs = frames.path[..., :3]
    return {
        "box_probe_r2": float(np.mean(r2[: len(BOX_AXES)])),
        "box_probe_r2_xyz": dict(zip(("x", "y", "z"), r2.tolist(), strict=True)),
        "box_probe_r2_state": float(np.mean(probe_r2(frames.states, frames.boxes)[: len(BOX_AXES)])),
        "box_probe_r2_all": float(np.mean(probe_r2(z, frames.boxes)[: len(BOX_AXES)])),
        "named_dims": {a: {"dim": model.m + d, "r2": r} for a, (d, r, _) in zip(BOX_AXES, dims, strict=True)},
        "box_pixel_recall": box_pixel_recall(inputs, recon[..., :3]),
        "box_pixel_recall_own": box_pixel_recall(inputs, own[..., :3]),
        "false_box_px": float((box_mask(recon[..., :3]) & ~box_mask(inputs)).sum() / len(inputs)),
        "input_box_px": float(box_mask(inputs).sum() / len(inputs)),
        "box_sweep_corr": box_sweep_corr(model, z[pick], frames, dims),
        "goal_err_cm": _cm(err, ("gx", "gy", "gz")),
        "gripper_err_cm": _cm(err, ("x", "y", "z")),
        "free_std_resets": free.std(axis=0).tolist(),
        "resets": len(z),
        "path_frames": len(frames.path),
    }
