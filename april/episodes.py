"""A batch of whole episodes, padded to T: the one shape that simulator and GP rollouts share.

The learner never asks where a batch came from (``source`` is for the reports only).
Step t of episode b is valid while ``t < lengths[b]``; ``states`` has one more row than
``actions`` (the state after the last action). Padding repeats the last state and holds zeros.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class EpisodeBatch(NamedTuple):
    states: np.ndarray  # (B, T+1, 6) s̄_t = (x, y, z, gx, gy, gz)
    actions: np.ndarray  # (B, T, 3)
    rewards: np.ndarray  # (B, T) the env's compute_reward
    lengths: np.ndarray  # (B,) int, actions taken (≤ T)
    success: np.ndarray  # (B,) bool, reached the goal within T
    source: str = "sim"  # "sim" | "gp" | "her" | ...

    @property
    def size(self) -> int:
        return int(self.states.shape[0])

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[1])

    def mask(self) -> np.ndarray:
        """(B, T) bool, True on valid steps."""
        return np.arange(self.horizon)[None, :] < self.lengths[:, None]

    def episode_lengths(self) -> np.ndarray:
        """The paper's metric per episode: actions until success, T on failure."""
        return np.where(self.success, self.lengths, self.horizon)

    @staticmethod
    def concat(batches: list[EpisodeBatch], source: str = "mixed") -> EpisodeBatch:
        if not batches:
            raise ValueError("concat needs at least one batch")
        return EpisodeBatch(
            states=np.concatenate([b.states for b in batches]),
            actions=np.concatenate([b.actions for b in batches]),
            rewards=np.concatenate([b.rewards for b in batches]),
            lengths=np.concatenate([b.lengths for b in batches]),
            success=np.concatenate([b.success for b in batches]),
            source=source,
        )
