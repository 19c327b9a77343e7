"""The Gaussian actor-critic: eq. (2)-(5) signs and scales, warm-up, the clipped likelihood."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from april.a2c import A2C, clipped_log_prob
from april.config import A2CConfig
from april.replay import Transitions

torch.set_num_threads(1)


def batch(n: int = 64, adv_sign: float = 1.0, seed: int = 0) -> tuple[A2C, Transitions]:
    """A learner and a batch whose returns sit |5| above (or below) the critic's current V."""
    agent = A2C(
        6, A2CConfig(warmup_iters=0, hidden=32, lr=1e-2, entropy=0.0, positive_advantage=False), seed=seed
    )
    rng = np.random.default_rng(seed)
    s = rng.normal(size=(n, 6)).astype(np.float32)
    a = rng.uniform(-0.9, 0.9, size=(n, 3)).astype(np.float32)
    with torch.no_grad():
        v = agent.net(torch.as_tensor(s))[2].numpy()
    return agent, Transitions(s, a, v + 5.0 * adv_sign)


def log_pi(agent: A2C, b: Transitions) -> torch.Tensor:
    with torch.no_grad():
        mu, log_std, _ = agent.net(torch.as_tensor(b.states))
        return clipped_log_prob(mu, log_std, torch.as_tensor(b.actions))


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_policy_step_follows_the_sign_of_the_advantage(sign: float) -> None:
    agent, b = batch(adv_sign=sign)
    before = log_pi(agent, b)
    loss = agent.loss(b, alpha=0.0, beta=1.0, eps=0.0)
    # L_p = −mean log π · A (eq. 4) with A = R − V = ±5 on every step
    assert float(loss.policy.detach()) == pytest.approx(float(-(before * 5.0 * sign).mean()), rel=1e-4)
    agent.cfg = agent.cfg.model_copy(update={"alpha": 0.0, "beta": 1.0})
    agent.update(b)
    after = log_pi(agent, b)
    change = float((after - before).mean())
    assert change * sign > 0.01, f"log π moved by {change} for advantage sign {sign}"


def test_value_loss_is_the_mean_squared_residual_and_descends() -> None:
    agent, b = batch(adv_sign=1.0)
    out = agent.loss(b, alpha=1.0, beta=0.0, eps=0.0)
    assert float(out.value) == pytest.approx(25.0, rel=1e-5)  # (R − V)² = 5² (eq. 2, squared)
    assert float(out.advantage) == pytest.approx(5.0, rel=1e-5)  # eq. (3)
    assert float(out.total) == pytest.approx(25.0, rel=1e-5)
    for _ in range(5):
        agent.update(b)
    assert float(agent.loss(b, 1.0, 0.0, 0.0).value) < 20.0


def test_entropy_bonus_raises_sigma() -> None:
    agent, b = batch()
    out = agent.loss(b, alpha=0.0, beta=0.0, eps=1.0)
    # H of a diagonal Gaussian: Σ (log σ + ½ log 2πe); the loss carries −ε·H
    expected = 3 * (A2CConfig().log_std_init + 0.5 * np.log(2 * np.pi * np.e))
    assert float(out.entropy) == pytest.approx(expected, rel=1e-5)
    assert float(out.total) == pytest.approx(-expected, rel=1e-5)
    agent.cfg = agent.cfg.model_copy(update={"alpha": 0.0, "beta": 0.0, "entropy": 1.0})
    s0 = float(agent.net.log_std.mean())
    agent.update(b)
    assert float(agent.net.log_std.mean()) > s0


def test_warmup_trains_only_the_critic() -> None:
    agent = A2C(6, A2CConfig(warmup_iters=3, hidden=32), seed=0)
    _, b = batch()
    actor0 = [p.detach().clone() for p in agent.net.actor.parameters()]
    std0 = agent.net.log_std.detach().clone()
    critic0 = [p.detach().clone() for p in agent.net.critic.parameters()]
    for _ in range(3):
        assert agent.warming_up and agent.weights() == (1.0, 0.0, 0.0)
        agent.update(b)
    assert all(torch.equal(p, q) for p, q in zip(actor0, agent.net.actor.parameters(), strict=True))
    assert torch.equal(std0, agent.net.log_std)
    assert not all(torch.equal(p, q) for p, q in zip(critic0, agent.net.critic.parameters(), strict=True))
    assert not agent.warming_up and agent.weights() == (agent.cfg.alpha, agent.cfg.beta, agent.cfg.entropy)


def test_clipped_log_prob_is_density_inside_and_tail_mass_on_the_edge() -> None:
    mu = torch.tensor([[0.3, -0.2, 0.9]])
    log_std = torch.tensor([-0.5, -0.5, -0.5])
    normal = torch.distributions.Normal(mu, log_std.exp())
    inside = torch.tensor([[0.1, 0.5, -0.7]])
    assert float(clipped_log_prob(mu, log_std, inside)) == pytest.approx(
        float(normal.log_prob(inside).sum()), rel=1e-5
    )
    edge = torch.tensor([[1.0, -1.0, 1.0]])
    upper = torch.log(1 - normal.cdf(torch.ones(1, 3)))
    lower = torch.log(normal.cdf(-torch.ones(1, 3)))
    expected = upper[0, 0] + lower[0, 1] + upper[0, 2]
    assert float(clipped_log_prob(mu, log_std, edge)) == pytest.approx(float(expected), rel=1e-4)


def test_act_is_bounded_and_deterministic_is_the_mean() -> None:
    agent = A2C(6, A2CConfig(hidden=16), seed=0)
    s = np.random.default_rng(0).normal(size=(100, 6))
    a = agent.policy(deterministic=False)(s)
    assert a.shape == (100, 3) and np.all(np.abs(a) <= 1.0)
    d1, d2 = agent.policy(True)(s), agent.policy(True)(s)
    np.testing.assert_array_equal(d1, d2)
    with torch.no_grad():
        mu = agent.net(torch.as_tensor(s, dtype=torch.float32))[0].clamp(-1, 1).numpy()
    np.testing.assert_allclose(d1, mu, rtol=1e-6)


def test_state_dict_round_trip() -> None:
    agent, b = batch()
    agent.update(b)
    other = A2C(6, agent.cfg, seed=1)
    other.load_state_dict(agent.state_dict())
    s = b.states[:5]
    np.testing.assert_array_equal(agent.policy(True)(s), other.policy(True)(s))
    assert other.updates == agent.updates
