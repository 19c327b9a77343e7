"""Imagined episodes (paper §3.1.2, §3.3): :class:`ModelEnv` rolls B episodes at once through the GP
dynamics model D̂ (:mod:`april.gp`), with the simulator's start states, goals, rewards and
termination, so the RL loop (:func:`april.pipeline.run`) can put them in Ω beside simulator ones.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from april.episodes import EpisodeBatch
from april.gp import GPDynamics

if TYPE_CHECKING:
    from april.envs.reach import ReachEnv


class ModelEnv:
    """Imagined rollouts of B episodes at once through a GP, with the simulator's interface.

    Start states and goals are drawn as the real env draws them (the arm's fixed initial gripper
    position, goals from ``env.sample_goal``); rewards are the env's own ``compute_reward``; an
    episode terminates on success (distance < ``env.cfg.distance_threshold``) and is truncated
    after T = ``env.cfg.max_steps`` actions, or after a step whose predictive std (max over the
    axes) exceeds ``GPConfig.max_std``. Rows that have finished are frozen: later :meth:`step`
    calls leave them unchanged and report them done again.
    """

    def __init__(self, gp: GPDynamics, env: ReachEnv) -> None:
        if not gp.fitted:
            raise ValueError("ModelEnv: the GP is not fitted; call GPDynamics.fit() first")
        self.gp, self.env = gp, env
        self.max_steps = int(env.cfg.max_steps)
        self.distance_threshold = float(env.cfg.distance_threshold)
        self.states = np.zeros((0, 6))
        self.terminated = np.zeros(0, dtype=bool)
        self.truncated = np.zeros(0, dtype=bool)
        self.t = 0
        self._rng: np.random.Generator = np.random.default_rng(0)

    def reset(
        self,
        n: int,
        rng: np.random.Generator,
        starts: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> np.ndarray:
        """Start n episodes; return their states s̄_0 (n, 6). ``starts``/``goals`` (n, 3) override."""
        if n < 1:
            raise ValueError(f"ModelEnv.reset: n must be ≥ 1, got {n}")
        start = np.broadcast_to(self.env.initial_gripper_pos, (n, 3)) if starts is None else starts
        goal = np.stack([self.env.sample_goal(rng) for _ in range(n)]) if goals is None else goals
        start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
        if start.shape != (n, 3) or goal.shape != (n, 3):
            raise ValueError(
                f"ModelEnv.reset: starts and goals must be ({n}, 3), got {start.shape}, {goal.shape}"
            )
        self.states = np.concatenate([start, goal], axis=1)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.t = 0
        self._rng = rng
        return self.states.copy()

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """Advance every running episode by one sampled GP step (eq. 6, 8).

        ``actions`` (n, 3) are clipped to [-1, 1] as the simulator clips them. Returns
        (states (n,6), rewards (n,), terminated (n,), truncated (n,), info) with info holding
        ``active`` (rows this call advanced), ``std`` (n,3), ``is_success``, ``distance`` and
        ``uncertain`` (truncated by ``GPConfig.max_std``).
        """
        n = len(self.states)
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != (n, 3):
            raise ValueError(f"ModelEnv.step: actions must have shape ({n}, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError("ModelEnv.step: actions must be finite")
        a = np.clip(a, -1.0, 1.0)
        active = ~self.done
        std = np.zeros((n, 3))
        uncertain = np.zeros(n, dtype=bool)
        if active.any():
            self.t += 1
            idx = np.flatnonzero(active)
            nxt, s = self.gp.sample_next(self.states[idx, :3], a[idx], self._rng)
            self.states[idx, :3] = nxt
            std[idx] = s
            success = np.asarray(self.env.is_success(nxt, self.states[idx, 3:]), dtype=bool)
            if self.gp.cfg.max_std is not None:
                uncertain[idx] = ~success & (s.max(axis=1) > self.gp.cfg.max_std)
            self.terminated[idx] = success
            self.truncated[idx] = ~success & (uncertain[idx] | (self.t >= self.max_steps))
        rewards = np.asarray(
            self.env.compute_reward(self.states[:, :3], self.states[:, 3:]), dtype=np.float64
        )
        dist = np.linalg.norm(self.states[:, :3] - self.states[:, 3:], axis=1)
        info = {
            "active": active,
            "std": std,
            "is_success": dist < self.distance_threshold,
            "distance": dist,
            "uncertain": uncertain,
        }
        return self.states.copy(), rewards, self.terminated.copy(), self.truncated.copy(), info

    @property
    def done(self) -> np.ndarray:
        """(n,) bool: rows that terminated or were truncated."""
        return self.terminated | self.truncated

    def rollout(
        self,
        policy: Callable[[np.ndarray], np.ndarray],
        n: int,
        rng: np.random.Generator,
        starts: np.ndarray | None = None,
        goals: np.ndarray | None = None,
    ) -> EpisodeBatch:
        """n imagined episodes under ``policy`` (states (B,6) → actions (B,3)), as an EpisodeBatch."""
        T = self.max_steps
        states = np.zeros((n, T + 1, 6))
        actions = np.zeros((n, T, 3))
        rewards = np.zeros((n, T))
        lengths = np.zeros(n, dtype=np.int64)
        s = self.reset(n, rng, starts, goals)
        states[:, 0] = s
        for t in range(T):
            active = ~self.done
            if not active.any():
                break
            a = np.zeros((n, 3))
            pa = np.asarray(policy(s[active]), dtype=np.float64)
            if pa.shape != (int(active.sum()), 3):
                raise ValueError(
                    f"ModelEnv.rollout: policy returned shape {pa.shape}, expected ({active.sum()}, 3)"
                )
            a[active] = np.clip(pa, -1.0, 1.0)
            s, r, _, _, _ = self.step(a)
            actions[active, t] = a[active]
            rewards[active, t] = r[active]
            lengths[active] += 1
            states[:, t + 1] = s
        # EpisodeBatch padding: after its last action a row repeats its last state
        last = np.minimum(np.arange(T + 1)[None, :], lengths[:, None])
        states = states[np.arange(n)[:, None], last]
        return EpisodeBatch(states, actions, rewards, lengths, self.terminated.copy(), source="gp")
