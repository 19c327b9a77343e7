"""Reference controllers: the scripted straight-line reference (`oracle_action`: not a floor; a learned
policy that saturates all three action components moves diagonally and beats it) and the random policy."""

from __future__ import annotations

import numpy as np

from april.envs.reach import ACTION_SCALE


def oracle_action(state: np.ndarray) -> np.ndarray:
    """Straight to the goal at full speed.

    The direction is gripper→goal; the largest component is saturated at ±1 (full speed in the
    action box) until the goal is within one step, where the action lands on it exactly.
    Batched over leading dims of ``state`` (..., 6).
    """
    s = np.asarray(state, dtype=np.float64)
    d = s[..., 3:6] - s[..., 0:3]
    peak = np.max(np.abs(d), axis=-1, keepdims=True)
    return d / np.maximum(peak, ACTION_SCALE)


def random_action(rng: np.random.Generator, batch: int | None = None) -> np.ndarray:
    """Uniform in [-1, 1]³ (the exploration policy of paper §4.1)."""
    return rng.uniform(-1.0, 1.0, size=(3,) if batch is None else (batch, 3))
