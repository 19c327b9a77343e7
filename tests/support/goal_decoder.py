"""A goal-drawing decoder for issue 26's tests (tests/test_decoder_goal.py, tests/viewer/test_goal_*.py).

One short seeded fit of the default auto-encoder (n = m = 6, ω = 1, eq. 9's plain L1) on `reach` with
its default drawing decoder (``perception.draw_epochs``, ``draw_lr``, ``draw_recon_weight``,
``draw_goal_weight``: what ``april bench perception`` measures), trained once per test process
(:func:`goal_decoder`, cached) whichever module asks first, plus what the tests read it with: held-out
frames, the image direction each goal axis takes, and the decoded sphere's pixels
(:mod:`april.decoder_checks`). ``model.decode(..., drawn=False)`` is the fit's own decoder, which
draws no goal.

Sized to be short (1,500 frames rendered in ≈ 10 s, 10 epochs and the drawing decoder in ≈ 45 s of
one core) and still draw the goal: 12 random episodes of 25 steps, each step rendered with 4
re-placed goals.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from april.config import EnvConfig, PerceptionConfig
from april.decoder_checks import centroid, goal_image_directions, goal_mask, near_goal

DRAWING = ("draw_epochs", "draw_lr", "draw_recon_weight", "draw_goal_weight")  # the defaults, reported
# The default network on a short schedule; the drawing decoder gets as many steps as a default run's
# (1,500 frames × 6 epochs / batch 16 ≈ 560; a default run: 5,400 × 3 / 32 ≈ 510), its other settings default.
FIT = {"epochs": 10, "batch_size": 16, "val_fraction": 0.0, "draw_epochs": 6}
TRAIN = {"episodes": 12, "max_steps": 25, "goal_resamples": 4, "seed": 11}
HELD_OUT = {"episodes": 3, "max_steps": 10, "goal_resamples": 3, "seed": 500}  # other resets, other goals
SWEEP_POINTS = 7


@dataclass
class GoalDecoder:
    """The trained model, its held-out frames and the goal axes' image directions (module doc)."""

    model: Any  # april.perception.PerceptionModel
    drawing: dict[str, float]  # the drawing decoder's settings (the config's defaults)
    frames: np.ndarray  # held-out (N, 64, 64, 3) uint8
    states: np.ndarray  # their s̄
    directions: dict[int, np.ndarray]  # goal dim → unit (col, row) image direction
    fit_s: float
    train_frames: int


@functools.lru_cache(maxsize=1)
def goal_decoder() -> GoalDecoder:
    """Fit once per process (module doc); every caller gets the same object."""
    import torch

    from april.envs import make
    from april.envs.dataset import collect_random
    from april.perception import train_perception

    torch.set_num_threads(1)
    ds = collect_random(
        EnvConfig(max_steps=TRAIN["max_steps"]),
        TRAIN["episodes"],
        seed=TRAIN["seed"],
        goal_resamples=TRAIN["goal_resamples"],
    )
    frames, states = ds.perception_frames()
    cfg = PerceptionConfig(n=6, m=6, omega=1.0, **FIT)
    model, report = train_perception(frames, states, cfg, seed=0)
    held = collect_random(
        EnvConfig(max_steps=HELD_OUT["max_steps"]),
        HELD_OUT["episodes"],
        seed=HELD_OUT["seed"],
        goal_resamples=HELD_OUT["goal_resamples"],
    )
    held_frames, held_states = held.perception_frames()
    env = make(EnvConfig())
    try:
        directions = goal_image_directions(env)
    finally:
        env.close()
    return GoalDecoder(
        model=model,
        drawing={k: getattr(cfg, k) for k in DRAWING},
        frames=held_frames,
        states=held_states,
        directions=directions,
        fit_s=float(report["fit_s"]),
        train_frames=int(report["train_frames"]),
    )


def drawing_figures(inputs: np.ndarray, recons: np.ndarray) -> dict[str, float]:
    """Goal pixels of reconstructions against their inputs: ``recall`` (the share of the inputs' goal
    pixels drawn goal-coloured), ``far_px`` (goal-coloured pixels a frame farther than
    :data:`april.decoder_checks.NEAR_PX` from every goal pixel of the input: red drawn elsewhere, or where the goal is
    hidden), ``near_px`` (the rest: the sphere drawn a pixel larger or off), ``input_px``."""
    m_in, m_out = goal_mask(inputs[..., :3]), goal_mask(recons[..., :3])
    near = near_goal(inputs[..., :3])
    n = len(inputs)
    return {
        "recall": float((m_in & m_out).sum() / max(1, m_in.sum())),
        "far_px": float((m_out & ~near).sum() / n),
        "near_px": float((m_out & near & ~m_in).sum() / n),
        "input_px": float(m_in.sum() / n),
    }


def sphere_positions(images: np.ndarray, direction: np.ndarray) -> list[float | None]:
    """Per image, the decoded sphere's centroid along ``direction`` (pixels), None where none is drawn."""
    out: list[float | None] = []
    for img in images:
        c = centroid(goal_mask(img[..., :3]))
        out.append(None if c is None else float(c @ direction))
    return out


def goal_sweep(
    model: Any, z: np.ndarray, dim: int, direction: np.ndarray, points: int = SWEEP_POINTS
) -> tuple[np.ndarray, list[float | None]]:
    """Goal dim ``dim`` of latent ``z`` swept over its training range (the viewer's slider range):
    the values and the decoded sphere's position along that axis's image ``direction``."""
    lo, hi = model.semantic_range[dim]
    values = np.linspace(lo, hi, points)
    sweep = np.repeat(np.asarray(z, dtype=np.float64)[None], points, axis=0)
    sweep[:, dim] = values
    return values, sphere_positions(np.asarray(model.decode(sweep)), direction)


def monotonic(positions: list[float | None], min_drawn: int = 4) -> bool:
    """At least ``min_drawn`` of the sweep's decodes show a sphere, and it moves forward each step
    between them (the sign of every successive difference positive)."""
    got = [p for p in positions if p is not None]
    return len(got) >= min_drawn and all(b > a for a, b in zip(got, got[1:], strict=False))
