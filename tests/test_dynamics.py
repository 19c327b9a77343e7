"""GP dynamics (eq. 6-8) and imagined episodes: recovery, variance, sampling, ModelEnv contract."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from april.config import EnvConfig, GPConfig
from april.envs import make
from april.envs.dataset import collect_random
from april.envs.policies import oracle_action, random_action
from april.gp import GPDynamics, LinearDynamics, gaussian_nlpd
from april.model_env import ModelEnv

torch.set_num_threads(1)

LOW, HIGH = np.array([1.2, 0.6, 0.4]), np.array([1.45, 0.9, 0.65])
NOISE = 5e-4  # m, synthetic transition noise


def synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A known, non-linear dynamics: Δ = 0.04 a + 0.01 sin(20 p_(y,z,x)) + N(0, NOISE²)."""
    rng = np.random.default_rng(seed)
    p = rng.uniform(LOW, HIGH, size=(n, 3))
    a = rng.uniform(-1, 1, size=(n, 3))
    d = 0.04 * a + 0.01 * np.sin(20.0 * p[:, [1, 2, 0]]) + NOISE * rng.standard_normal((n, 3))
    return p, a, p + d


def truth(p: np.ndarray, a: np.ndarray) -> np.ndarray:
    return 0.04 * a + 0.01 * np.sin(20.0 * p[:, [1, 2, 0]])


FAST = GPConfig(train_iters=80, lr=0.1)


@pytest.fixture(scope="module")
def synth_gp() -> GPDynamics:
    return GPDynamics(FAST).fit(*synthetic(200, seed=0))


@pytest.mark.parametrize("kernel", ["rbf", "matern52"])
def test_recovers_synthetic_dynamics(kernel: str) -> None:
    gp = GPDynamics(FAST.model_copy(update={"kernel": kernel})).fit(*synthetic(200, seed=0))
    p, a, _ = synthetic(300, seed=1)
    mean, var = gp.predict(p, a)
    rmse = float(np.sqrt(np.mean((mean - truth(p, a)) ** 2)))
    lin = LinearDynamics().fit(*synthetic(200, seed=0))
    lin_rmse = float(np.sqrt(np.mean((lin.predict(p, a)[0] - truth(p, a)) ** 2)))
    # The sine part (5 rad across the box) leaves a linear fit ~5 mm off; the GP must recover it.
    assert rmse < 1.5e-3, f"{kernel}: GP RMSE {rmse * 1e3:.2f} mm (linear {lin_rmse * 1e3:.2f} mm)"
    assert rmse < 0.3 * lin_rmse
    assert np.all(var > 0)
    assert gp.train_loss[-1] < gp.train_loss[0]


def test_variance_grows_away_from_data(synth_gp: GPDynamics) -> None:
    p, a, _ = synthetic(100, seed=2)
    _, var_near = synth_gp.predict(p, a)
    _, var_far = synth_gp.predict(p + 0.5, a)  # half a metre outside the data box
    assert np.median(var_far) > 10 * np.median(var_near)
    # near the data the std is about the noise level, far below the ~10 mm prior std
    assert NOISE / 3 < np.sqrt(np.median(var_near)) < 4 * NOISE


def test_cache_matches_gpytorch_exact(synth_gp: GPDynamics) -> None:
    p, a, _ = synthetic(100, seed=3)
    p = np.concatenate([p, p + 0.3])  # near and away from the data
    a = np.concatenate([a, a])
    mean, var = synth_gp.predict(p, a)
    mean_ex, var_ex = synth_gp.exact_predict(p, a)
    np.testing.assert_allclose(mean, mean_ex, rtol=0, atol=1e-6)  # float32 predictions: within 1 µm
    rel = np.abs(var - var_ex) / var_ex  # gp.var_tol = 0.01: ~1% on average, a few % at worst
    assert rel.mean() < 0.02 and rel.max() < 0.1, f"variance error mean {rel.mean():.3%}, max {rel.max():.3%}"
    assert np.all(var >= var_ex * (1 - 1e-6))  # truncation only over-estimates the variance


def test_sampling_shapes_reproducible_and_unbiased(synth_gp: GPDynamics) -> None:
    p, a, _ = synthetic(5, seed=4)
    nxt, std = synth_gp.sample_next(p, a, np.random.default_rng(7))
    assert nxt.shape == (5, 3) and std.shape == (5, 3)
    again, _ = synth_gp.sample_next(p, a, np.random.default_rng(7))
    other, _ = synth_gp.sample_next(p, a, np.random.default_rng(8))
    np.testing.assert_array_equal(nxt, again)
    assert not np.allclose(nxt, other)
    n = 20_000
    big_p, big_a = np.repeat(p[:1], n, axis=0), np.repeat(a[:1], n, axis=0)
    draws, s = synth_gp.sample_next(big_p, big_a, np.random.default_rng(9))
    mean, var = synth_gp.predict(p[:1], a[:1])
    np.testing.assert_allclose(draws.mean(0), p[0] + mean[0], atol=5 * np.sqrt(var[0] / n).max())
    np.testing.assert_allclose(draws.std(0), np.sqrt(var[0]), rtol=0.05)
    np.testing.assert_allclose(s[0], np.sqrt(var[0]), rtol=1e-4)  # float32: batch-size rounding


def test_sample_false_gives_the_mean(synth_gp: GPDynamics) -> None:
    p, a, _ = synthetic(4, seed=5)
    gp = synth_gp.replace(sample=False)
    nxt, _ = gp.sample_next(p, a, np.random.default_rng(0))
    np.testing.assert_allclose(nxt, p + synth_gp.predict(p, a)[0])


def test_save_load_roundtrip(synth_gp: GPDynamics, tmp_path) -> None:
    path = synth_gp.save(tmp_path / "gp.pt")
    gp = GPDynamics.load(path)
    p, a, _ = synthetic(20, seed=6)
    for got, want in zip(gp.predict(p, a), synth_gp.predict(p, a), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-14)
    assert gp.cfg == synth_gp.cfg


def test_gp_beats_linear_on_nlpd(synth_gp: GPDynamics) -> None:
    p, a, p2 = synthetic(300, seed=10)
    lin = LinearDynamics().fit(*synthetic(200, seed=0))
    assert gaussian_nlpd(synth_gp, p, a, p2) < gaussian_nlpd(lin, p, a, p2) - 1.0


@pytest.mark.parametrize(
    ("args", "match"),
    [
        ((np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3))), "at least 2 transitions"),
        ((np.full((4, 3), np.nan), np.zeros((4, 3)), np.zeros((4, 3))), "pos has 4 rows with NaN"),
        ((np.zeros((4, 3)), np.zeros((5, 3)), np.zeros((4, 3))), "same N"),
        ((np.zeros((4, 2)), np.zeros((4, 3)), np.zeros((4, 3))), r"pos must have shape \(N, 3\)"),
    ],
)
def test_bad_fit_input_fails_clearly(args: tuple[np.ndarray, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        GPDynamics(FAST).fit(*args)


def test_bad_query_and_unfitted_fail_clearly(synth_gp: GPDynamics) -> None:
    with pytest.raises(RuntimeError, match="call fit"):
        GPDynamics(FAST).predict(np.zeros((1, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match=r"shape \(B, 3\)"):
        synth_gp.predict(np.zeros((2, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="only sample and max_std"):
        synth_gp.replace(kernel="matern52")


# --- imagined episodes on the real reach env ------------------------------------------------------
@pytest.fixture(scope="module")
def reach_model() -> tuple[GPDynamics, object]:
    env = make("reach", render=False)
    ds = collect_random(EnvConfig(render=False), episodes=4, seed=0)
    gp = GPDynamics.from_dataset(ds, GPConfig(train_iters=60, lr=0.1))
    yield gp, env
    env.close()


def _check_episodes(batch, env, T: int) -> None:
    assert batch.source == "gp"
    assert np.all(batch.lengths <= T) and np.all(batch.lengths >= 1)
    goals = batch.states[:, 0, 3:]
    np.testing.assert_array_equal(batch.states[:, :, 3:], np.repeat(goals[:, None], T + 1, axis=1))
    dist = np.linalg.norm(batch.states[:, :, :3] - batch.states[:, :, 3:], axis=-1)
    for b in range(batch.size):
        n = batch.lengths[b]
        want = env.compute_reward(batch.states[b, 1 : n + 1, :3], goals[b][None].repeat(n, 0))
        np.testing.assert_array_equal(batch.rewards[b, :n], want)
        assert np.all(batch.rewards[b, n:] == 0) and np.all(batch.actions[b, n:] == 0)
        assert np.all(dist[b, 1:n] >= env.cfg.distance_threshold)  # never successful before the end
        assert batch.success[b] == (dist[b, n] < env.cfg.distance_threshold)
        np.testing.assert_array_equal(batch.states[b, n:], np.repeat(batch.states[b, n][None], T + 1 - n, 0))


def test_oracle_imagined_episodes_stop_on_success(reach_model) -> None:
    gp, env = reach_model
    menv = ModelEnv(gp, env)
    batch = menv.rollout(oracle_action, 64, np.random.default_rng(0))
    _check_episodes(batch, env, env.cfg.max_steps)
    assert batch.success.mean() > 0.9, f"oracle success in the GP {batch.success.mean():.2f}"
    assert batch.episode_lengths().mean() < 8
    np.testing.assert_allclose(batch.states[:, 0, :3], np.repeat(env.initial_gripper_pos[None], 64, 0))


def test_random_policy_episodes_never_exceed_T(reach_model) -> None:
    gp, env = reach_model
    gp_free = gp.replace(max_std=None)
    rng = np.random.default_rng(1)
    batch = ModelEnv(gp_free, env).rollout(lambda s: random_action(rng, len(s)) * 3, 32, rng)
    _check_episodes(batch, env, env.cfg.max_steps)
    assert np.all(batch.lengths[~batch.success] == env.cfg.max_steps)
    assert (~batch.success).sum() > 16  # random actions rarely reach the goal


def test_uncertainty_stop_truncates(reach_model) -> None:
    gp, env = reach_model
    tight = gp.replace(max_std=1e-6)
    menv = ModelEnv(tight, env)
    menv.reset(8, np.random.default_rng(2))
    far = np.array([[0.0, 0.0, 0.0]] * 8)
    states, rewards, term, trunc, info = menv.step(far)
    assert np.all(trunc) and np.all(info["uncertain"]) and not np.any(term)
    frozen, _, term2, trunc2, info2 = menv.step(np.ones((8, 3)))  # finished rows stay frozen
    np.testing.assert_array_equal(frozen, states)
    assert np.all(trunc2) and not np.any(info2["active"])


def test_model_env_bad_input(reach_model) -> None:
    gp, env = reach_model
    menv = ModelEnv(gp, env)
    menv.reset(4, np.random.default_rng(3))
    with pytest.raises(ValueError, match=r"actions must have shape \(4, 3\)"):
        menv.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="not fitted"):
        ModelEnv(GPDynamics(), env)
