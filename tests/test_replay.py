"""Replay buffer Ω, Monte-Carlo returns (eq. 1) and HER relabelling (paper §3.1, §3.1.1)."""

from __future__ import annotations

import numpy as np
import pytest

from april.config import ConfigError, load_config
from april.envs import make
from april.episodes import EpisodeBatch
from april.replay import ReplayBuffer, discounted_returns, her_relabel


@pytest.fixture(scope="module")
def env():
    e = make("reach", render=False)
    yield e
    e.close()


def reference_returns(
    rewards: list[float], gamma: float, success: bool, tail: bool, horizon: int
) -> list[float]:
    """A plain loop over one episode: R_t = Σ_k γ^(k-t) r_k (+ the failure tail)."""
    j = len(rewards)
    out = []
    for t in range(j):
        r = sum(gamma ** (k - t) * rewards[k] for k in range(t, j))
        if tail and not success:
            r += gamma ** (j - t) * (-1.0 / (1.0 - gamma)) if gamma < 1.0 else -(horizon - j)
        out.append(r)
    return out


def make_batch(lengths: list[int], horizon: int, rng: np.random.Generator) -> EpisodeBatch:
    b = len(lengths)
    rewards = np.zeros((b, horizon))
    success = np.zeros(b, dtype=bool)
    for i, j in enumerate(lengths):
        rewards[i, :j] = -1.0
        if j < horizon:  # ends early: a success, the last reward is 0
            rewards[i, j - 1] = 0.0
            success[i] = True
        rewards[i, j:] = rng.normal(size=horizon - j)  # padding must be ignored
    return EpisodeBatch(
        np.zeros((b, horizon + 1, 6)), np.zeros((b, horizon, 3)), rewards, np.array(lengths), success
    )


@pytest.mark.parametrize("gamma", [0.0, 0.5, 0.95, 1.0])
@pytest.mark.parametrize("tail", [False, True])
def test_returns_match_a_plain_loop(gamma: float, tail: bool) -> None:
    rng = np.random.default_rng(0)
    horizon = 7
    lengths = [1, 3, 6, 7, 7]
    batch = make_batch(lengths, horizon, rng)
    batch.rewards[3, :7] = rng.choice([-1.0, 0.0], size=7)  # arbitrary rewards on a full episode
    got = discounted_returns(batch.rewards, batch.lengths, gamma, batch.success, failure_tail=tail)
    for i, j in enumerate(lengths):
        ref = reference_returns(list(batch.rewards[i, :j]), gamma, bool(batch.success[i]), tail, horizon)
        np.testing.assert_allclose(got[i, :j], ref, rtol=1e-12, atol=1e-12)
        assert np.all(got[i, j:] == 0.0)


def test_failure_tail_makes_late_failed_states_as_bad_as_early_ones() -> None:
    batch = make_batch([50], 50, np.random.default_rng(0))
    plain = discounted_returns(batch.rewards, batch.lengths, 0.95, batch.success, failure_tail=False)
    tailed = discounted_returns(batch.rewards, batch.lengths, 0.95, batch.success, failure_tail=True)
    assert plain[0, -1] == pytest.approx(-1.0)
    np.testing.assert_allclose(tailed[0], -20.0)  # −1/(1−γ) at every step


def line_episode(env, goal: np.ndarray, n_steps: int) -> EpisodeBatch:
    """A hand-made failed episode: the gripper moves +2 cm in x per step, far from ``goal``."""
    horizon = 10
    start = env.initial_gripper_pos
    states = np.zeros((1, horizon + 1, 6))
    for t in range(horizon + 1):
        states[0, t, :3] = start + np.array([0.02 * min(t, n_steps), 0.0, 0.0])
        states[0, t, 3:] = goal
    actions = np.zeros((1, horizon, 3))
    actions[0, :n_steps, 0] = 0.4
    rewards = np.zeros((1, horizon))
    rewards[0, :n_steps] = env.compute_reward(states[0, 1 : n_steps + 1, :3], states[0, 1 : n_steps + 1, 3:])
    return EpisodeBatch(states, actions, rewards, np.array([n_steps]), np.array([False]))


def test_her_relabels_goals_rewards_lengths_and_returns(env) -> None:
    far_goal = env.initial_gripper_pos + np.array([0.0, 0.15, 0.0])
    ep = line_episode(env, far_goal, n_steps=8)
    assert np.all(ep.rewards[0, :8] == -1.0)
    k = 200
    her = her_relabel(ep, k, np.random.default_rng(1), env.compute_reward, env.is_success)
    assert her.size == k and her.source == "her" and her.success.all()
    start = env.initial_gripper_pos
    seen = set()
    for b in range(k):
        goal = her.states[b, 0, 3:]
        np.testing.assert_allclose(her.states[b, :, 3:], np.broadcast_to(goal, (11, 3)))  # every state
        i = round((goal[0] - start[0]) / 0.02)  # the achieved step the goal was taken from
        assert 1 <= i <= 8
        np.testing.assert_allclose(goal, ep.states[0, i, :3])
        seen.add(i)
        # success as soon as the gripper is within 5 cm: 2 cm steps reach it 2 steps early
        j = max(1, i - 2)
        assert her.lengths[b] == j
        expected = [-1.0] * (j - 1) + [0.0]
        np.testing.assert_array_equal(her.rewards[b, :j], expected)
        assert np.all(her.rewards[b, j:] == 0) and np.all(her.actions[b, j:] == 0)
        np.testing.assert_allclose(her.actions[b, :j], ep.actions[0, :j])
        np.testing.assert_allclose(her.states[b, j:], np.broadcast_to(her.states[b, j], (11 - j, 6)))
    assert seen == set(range(1, 9))  # the future strategy draws every later achieved state
    # returns of the relabelled copies, as the buffer computes them
    buf = ReplayBuffer(capacity=k, horizon=10, gamma=0.9)
    buf.add(her)
    for b in range(5):
        j = int(her.lengths[b])
        ref = reference_returns(list(her.rewards[b, :j]), 0.9, True, True, 10)
        np.testing.assert_allclose(buf.returns[b, :j], ref, rtol=1e-6)


def test_her_with_k_zero_is_empty(env) -> None:
    ep = line_episode(env, env.initial_gripper_pos + 0.1, 5)
    assert her_relabel(ep, 0, np.random.default_rng(0), env.compute_reward, env.is_success).size == 0


def numbered_batch(first: int, n: int, horizon: int = 5) -> EpisodeBatch:
    """n episodes whose states carry their number (column 0) and step (column 1); lengths 1..horizon."""
    ids = np.arange(first, first + n, dtype=np.float64)
    states = np.broadcast_to(ids[:, None, None], (n, horizon + 1, 6)).copy()
    states[:, :, 1] = np.arange(horizon + 1)
    lengths = 1 + (np.arange(first, first + n) % horizon)
    rewards = -np.ones((n, horizon))
    return EpisodeBatch(states, np.zeros((n, horizon, 3)), rewards, lengths, np.zeros(n, dtype=bool))


def test_buffer_forgets_oldest_first() -> None:
    buf = ReplayBuffer(capacity=6, horizon=5)
    buf.add(numbered_batch(0, 4))
    assert len(buf) == 4
    buf.add(numbered_batch(4, 4))
    assert len(buf) == 6 and buf.added == 8
    assert sorted(buf.states[:, 0, 0].tolist()) == [2, 3, 4, 5, 6, 7]  # 0 and 1 forgotten
    buf.add(numbered_batch(8, 10))  # more than M at once: only the newest M stay
    assert sorted(buf.states[:, 0, 0].tolist()) == [12, 13, 14, 15, 16, 17]


def test_sampling_is_uniform_over_stored_steps() -> None:
    buf = ReplayBuffer(capacity=10, horizon=5)
    batch = numbered_batch(0, 10)
    buf.add(batch)
    s = buf.sample(60_000, np.random.default_rng(0))
    ids = s.states[:, 0].astype(int)
    counts = np.bincount(ids, minlength=10)
    expected = 60_000 * batch.lengths / batch.lengths.sum()  # ∝ episode length: uniform per step
    np.testing.assert_allclose(counts, expected, rtol=0.08)
    assert s.returns.shape == (60_000,) and s.actions.shape == (60_000, 3)
    # every stored step (episode, t < length) is drawn; no padded step ever is
    steps = s.states[:, 1].astype(int)
    assert np.all(steps < batch.lengths[ids])
    assert len(set(zip(ids.tolist(), steps.tolist(), strict=True))) == int(batch.lengths.sum())


def test_buffer_refuses_bad_arguments() -> None:
    with pytest.raises(ValueError, match="replay.capacity"):
        ReplayBuffer(capacity=0, horizon=5)
    with pytest.raises(ValueError, match="a2c.gamma"):
        ReplayBuffer(capacity=5, horizon=5, gamma=1.5)
    with pytest.raises(ValueError, match="no steps"):
        ReplayBuffer(capacity=5, horizon=5).sample(3, np.random.default_rng(0))


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("a2c.gamma=1.5", "a2c.gamma"),
        ("a2c.gamma=-0.1", "a2c.gamma"),
        ("replay.capacity=0", "replay.capacity"),
        ("budget.iterations=-1", "budget.iterations"),
        ("her.k=-2", "her.k"),
        ("a2c.warmup_iters=-5", "a2c.warmup_iters"),
    ],
)
def test_bad_config_is_refused_with_the_field_name(override: str, field: str) -> None:
    with pytest.raises(ConfigError, match=rf"^{field}: "):
        load_config(None, [override])
