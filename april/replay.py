"""Episode replay buffer Ω with Monte-Carlo returns (paper §3.1, eq. 1) and HER relabelling (§3.1.1).

Ω = {e : |Ω| < M} keeps whole episodes e = {(s_t, a_t, R_t) : t < j ≤ T}; the oldest episode is
forgotten first once M are stored. R_t is computed once, when the episode is added; log π(a_t|s_t)
and V(s_t) are *not* stored: the learner recomputes them under its current networks at training
time, as the paper says. Batches are drawn uniformly over stored steps (an episode of length j is
j times as likely as a one-step episode).

HER (Andrychowicz et al. 2017, "future" strategy, whole episodes): each copy of an episode of
length j takes as its goal the achieved position s_i^{xyz} of one step i ~ U{1..j} (a state reached
later than the start), writes it into the goal coordinates of every state, recomputes the rewards
with the env's own ``compute_reward``, and is truncated at its first success (which exists: at
step i−1 the achieved position *is* the goal). Its returns are recomputed when it is added to Ω.
It needs only s̄ and the reward function, so simulator and imagined episodes relabel alike.

Departure from the paper, named: an episode that ends *without* success (truncated at T, or an
imagined episode stopped by the GP's uncertainty bound) gets, by default
(``ReplayConfig.failure_tail``), the discounted tail of the −1 rewards it would keep collecting,
γ^{j−t}·(−1/(1−γ)), added to its Monte-Carlo return. Without it a state late in a failed episode
looks nearly free (few steps were left to count), so V(s) would depend on the time remaining, which
s̄ does not contain. With γ = 1 the tail counts the T − j steps left to the horizon instead.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from typing import Any, NamedTuple

import numpy as np

from april.config import RunConfig
from april.episodes import EpisodeBatch

ACHIEVED = slice(0, 3)  # s̄ columns holding the achieved position (x, y, z)
GOAL = slice(3, 6)  # s̄ columns holding the desired goal (gx, gy, gz)

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
SuccessFn = Callable[[np.ndarray, np.ndarray], np.ndarray]


class Transitions(NamedTuple):
    """A training batch of single steps: s_t, a_t and the stored return R_t."""

    states: np.ndarray  # (N, D)
    actions: np.ndarray  # (N, A)
    returns: np.ndarray  # (N,)


def discounted_returns(
    rewards: np.ndarray,
    lengths: np.ndarray,
    gamma: float,
    success: np.ndarray | None = None,
    failure_tail: bool = False,
) -> np.ndarray:
    """R_t = Σ_{k=t}^{j-1} γ^{k-t} r_k (eq. 1) per episode, zero on padded steps; (B, T).

    With ``failure_tail`` (needs ``success``), unsuccessful episodes add γ^{j-t}·(−1/(1−γ)) (or
    −(T−j) when γ = 1): see the module doc.
    """
    r = np.asarray(rewards, dtype=np.float64)
    lengths = np.asarray(lengths)
    b, horizon = r.shape
    valid = np.arange(horizon)[None, :] < lengths[:, None]
    r = np.where(valid, r, 0.0)
    tail = np.zeros(b)
    if failure_tail:
        if success is None:
            raise ValueError("discounted_returns: failure_tail needs the success flags")
        failed = ~np.asarray(success, dtype=bool)
        tail = np.where(failed, -1.0 / (1.0 - gamma) if gamma < 1.0 else -(horizon - lengths), 0.0)
    out = np.zeros_like(r)
    acc = tail.copy()
    for t in range(horizon - 1, -1, -1):
        # on padded steps acc holds the tail, so the last valid step sees r_{j-1} + γ·tail
        acc = np.where(valid[:, t], r[:, t] + gamma * acc, tail)
        out[:, t] = np.where(valid[:, t], acc, 0.0)
    return out


def her_relabel(
    batch: EpisodeBatch,
    k: int,
    rng: np.random.Generator,
    compute_reward: RewardFn,
    is_success: SuccessFn,
) -> EpisodeBatch:
    """k relabelled copies of every non-empty episode (future strategy); see the module doc.

    ``compute_reward(achieved, desired)`` and ``is_success(achieved, desired)`` are the env's own,
    batched over leading dims. Returns an EpisodeBatch with source "her" (k·B' episodes, B' the
    episodes with at least one step), every one successful.
    """
    if k < 0:
        raise ValueError(f"her.k: must be ≥ 0, got {k}")
    keep = np.flatnonzero(batch.lengths > 0)
    idx = np.repeat(keep, k)
    n, horizon = len(idx), batch.horizon
    if n == 0:
        return EpisodeBatch(
            batch.states[:0],
            batch.actions[:0],
            batch.rewards[:0],
            batch.lengths[:0],
            batch.success[:0],
            "her",
        )
    old_len = batch.lengths[idx]
    # step i ∈ {1..j}: s_i is the position after action i-1, reached later than the start
    i = rng.integers(1, old_len + 1)
    goal = batch.states[idx, i][:, ACHIEVED]  # (n, 3)
    states = batch.states[idx].astype(np.float64, copy=True)
    states[:, :, GOAL] = goal[:, None, :]
    achieved_next = states[:, 1:, ACHIEVED]  # (n, T, 3): the position after action t
    desired = np.broadcast_to(goal[:, None, :], achieved_next.shape)
    t = np.arange(horizon)[None, :]
    hit = np.asarray(is_success(achieved_next, desired), dtype=bool) & (t < old_len[:, None])
    # the first success exists: at t = i-1 the achieved position equals the goal
    lengths = hit.argmax(axis=1) + 1
    valid = t < lengths[:, None]
    rewards = np.where(valid, np.asarray(compute_reward(achieved_next, desired), dtype=np.float64), 0.0)
    actions = np.where(valid[:, :, None], batch.actions[idx], 0.0)
    # padding repeats the state after the last action (EpisodeBatch convention)
    t_state = np.minimum(np.arange(horizon + 1)[None, :], lengths[:, None])
    states = np.take_along_axis(states, t_state[:, :, None], axis=1)
    return EpisodeBatch(states, actions, rewards, lengths.astype(np.int64), np.ones(n, dtype=bool), "her")


class ReplayBuffer:
    """FIFO buffer Ω of at most M episodes with their returns R_t (paper §3.1); see the module doc."""

    def __init__(
        self,
        capacity: int,
        horizon: int,
        state_dim: int = 6,
        action_dim: int = 3,
        gamma: float = 0.95,
        failure_tail: bool = True,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"replay.capacity: M must be ≥ 1, got {capacity}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"a2c.gamma: must lie in [0, 1], got {gamma}")
        self.capacity, self.horizon, self.gamma, self.failure_tail = capacity, horizon, gamma, failure_tail
        self.states = np.zeros((capacity, horizon, state_dim), dtype=np.float32)
        self.actions = np.zeros((capacity, horizon, action_dim), dtype=np.float32)
        self.returns = np.zeros((capacity, horizon), dtype=np.float32)
        self.lengths = np.zeros(capacity, dtype=np.int64)
        self.added = 0  # episodes ever added; the next one goes to slot added % M

    def __len__(self) -> int:
        return min(self.added, self.capacity)

    def add(self, batch: EpisodeBatch) -> None:
        """Store every episode of ``batch`` (returns computed now, eq. 1), forgetting the oldest."""
        if batch.horizon != self.horizon:
            raise ValueError(f"replay: episodes have horizon {batch.horizon}, the buffer {self.horizon}")
        ret = discounted_returns(batch.rewards, batch.lengths, self.gamma, batch.success, self.failure_tail)
        n = batch.size
        if n > self.capacity:  # only the newest M survive anyway
            keep = slice(n - self.capacity, n)
            batch = EpisodeBatch(*(a[keep] for a in batch[:5]), batch.source)
            ret, n = ret[keep], self.capacity
        slots = (self.added + np.arange(n)) % self.capacity
        self.states[slots] = batch.states[:, :-1]
        self.actions[slots] = batch.actions
        self.returns[slots] = ret
        self.lengths[slots] = batch.lengths
        self.added += n

    def sample(self, n: int, rng: np.random.Generator) -> Transitions:
        """n steps drawn uniformly (with replacement) over all stored steps."""
        cum = np.cumsum(self.lengths)
        total = int(cum[-1]) if len(cum) else 0
        if total == 0:
            raise ValueError("replay: the buffer holds no steps yet; add episodes before sampling")
        flat = rng.integers(0, total, size=n)
        ep = np.searchsorted(cum, flat, side="right")
        t = flat - (cum[ep] - self.lengths[ep])
        return Transitions(self.states[ep, t], self.actions[ep, t], self.returns[ep, t])


def add_with_her(
    buffer: ReplayBuffer, batch: EpisodeBatch, k: int, env: Any, rng: np.random.Generator
) -> None:
    """Put ``batch`` and ``k`` relabelled copies of every episode (:func:`her_relabel`; none for k = 0)
    into Ω; ``env`` scores a relabelled step (``compute_reward``, ``is_success``)."""
    buffer.add(batch)
    if k > 0:
        buffer.add(her_relabel(batch, k, rng, env.compute_reward, env.is_success))


def fill_replay(
    cfg: RunConfig, dim: int, her_k: int, episodes: Iterable[EpisodeBatch], env: Any, rng: np.random.Generator
) -> ReplayBuffer:
    """A run's Ω (``replay.capacity`` episodes of inputs of size ``dim``, returns at ``a2c.gamma``)
    filled with ``episodes``, each with its ``her_k`` HER copies (:func:`add_with_her`)."""
    buf = ReplayBuffer(
        cfg.replay.capacity, cfg.env.max_steps, dim, 3, cfg.a2c.gamma, failure_tail=cfg.replay.failure_tail
    )
    for batch in episodes:
        add_with_her(buf, batch, her_k, env, rng)
    return buf
