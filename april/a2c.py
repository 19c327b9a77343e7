"""Gaussian advantage actor-critic trained off the replay buffer (paper §3.1, eq. 2-5).

Actor π(a|s) = N(μ_θ(s), σ²) over the 3-D action (Δx, Δy, Δz) with a state-independent, learned
log σ (clamped below at ``A2CConfig.log_std_min``); critic V_θ(s). Both are MLPs (two hidden
layers, tanh) on the input normalised by a fixed mean and std taken from the first buffer fill.

Loss (eq. 5), minimised with Adam and a global gradient-norm clip:

    L_RL = α·L_v + β·L_p + ε·H
    L_v  = mean (R_t − V(s_t))²                         eq. (2), squared
    A_t  = R_t − V(s_t)  (V detached)                   eq. (3), the paper's approximation
    L_p  = −mean log π(a_t|s_t)·max(A_t, 0)             eq. (4), sign: descent makes A > 0 likelier
    H    = −mean entropy(π(·|s_t))                      sign: descent *raises* the entropy

For the first ``warmup_iters`` gradient updates α = 1, β = 0, ε = 0 (the paper's value warm-up);
afterwards α, β, ε are ``A2CConfig.alpha/beta/entropy``. log π and V are recomputed under the
current networks for every batch (nothing stale is read from the buffer).

**Positive advantages** (``A2CConfig.positive_advantage``, default on; a departure). The buffer
holds episodes of many older policies (and HER copies, whose actions were drawn for another
goal), and eq. (4) is applied to them without importance weights, as the paper does. For such
off-policy data the gradient of L_p with respect to μ is Cov(a, A)/σ², which does not depend on
μ: with the signed A, μ is pushed away from every worse-than-expected old action without bound.
We measured it: μ grows past the action box (or saturates a tanh), all three axes go bang-bang,
and the policy collapses soon after it first succeeds (``april bench agent``, ablation
``signed_advantage``). With max(A, 0), as self-imitation learning (Oh et al. 2018) trains A2C on
replayed Monte-Carlo returns, the step pulls μ toward the better-than-expected actions only: a
bounded, advantage-weighted regression that converges. ``positive_advantage=false`` restores the
signed eq. (4).

Action bounds: **clipped**, not squashed (``A2CConfig.bound_mean`` false by default). The env
clips to [−1, 1]³, and the scripted oracle saturates its largest component, so the best actions
lie *on* the box edge, where a tanh squash needs unbounded pre-activations. A sample is clipped
before it is executed and stored, and log π of a stored action is the *censored* Gaussian
likelihood of the clipped sample (Fujita & Maeda 2018, "Clipped Action Policy Gradient"): the
density inside the box, and the tail mass P(x ≥ 1) = Φ((μ−1)/σ) (resp. P(x ≤ −1)) on the edge.
That is exact for what was executed, and its gradient fades once the edge is nearly certain, so
μ settles just past the edge. The test action is clip(μ). H is the entropy of the unclipped
Gaussian (a named departure: it only moves log σ).

Departures from the paper, named: max(A, 0); the squared L_v; the signs above; the censored
likelihood; the fixed input normaliser; the clamp on log σ; the gradient clip.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch
from torch import nn

from april.config import A2CConfig
from april.replay import Transitions

EDGE = 1.0 - 1e-6  # |a| at or beyond this is an action on the box edge (clipped)
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)


def _mlp(inp: int, hidden: int, out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inp, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, out)
    )


def clipped_log_prob(mu: torch.Tensor, log_std: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
    """log π(a|s) of actions clipped to [−1, 1]: Gaussian density inside, tail mass on the edge; (N,)."""
    std = log_std.exp()
    z = (a - mu) / std
    inside = -0.5 * z**2 - log_std - _HALF_LOG_2PI
    upper = torch.special.log_ndtr((mu - 1.0) / std)  # log P(x ≥ 1)
    lower = torch.special.log_ndtr((-1.0 - mu) / std)  # log P(x ≤ −1)
    lp = torch.where(a >= EDGE, upper, torch.where(a <= -EDGE, lower, inside))
    return lp.sum(-1)


class Losses(NamedTuple):
    """The terms of eq. (5) on one batch (tensors; ``total`` carries the gradient)."""

    total: torch.Tensor
    value: torch.Tensor  # L_v
    policy: torch.Tensor  # L_p
    entropy: torch.Tensor  # mean entropy of π (the bonus is −ε·this)
    advantage: torch.Tensor  # mean A


class ActorCritic(nn.Module):
    """μ_θ(s), log σ and V_θ(s) with a fixed input normaliser (see the module doc)."""

    def __init__(self, obs_dim: int, cfg: A2CConfig, action_dim: int = 3) -> None:
        super().__init__()
        self.cfg = cfg
        self.actor = _mlp(obs_dim, cfg.hidden, action_dim)
        self.critic = _mlp(obs_dim, cfg.hidden, 1)
        self.log_std = nn.Parameter(torch.full((action_dim,), float(cfg.log_std_init)))
        self.register_buffer("obs_mean", torch.zeros(obs_dim))
        self.register_buffer("obs_std", torch.ones(obs_dim))
        # small last actor layer: the first policy is near N(0, σ²), the random exploration policy
        nn.init.orthogonal_(self.actor[-1].weight, gain=0.01)
        nn.init.zeros_(self.actor[-1].bias)

    def set_normalizer(self, states: np.ndarray) -> None:
        """Fix the input mean and std from a sample of inputs (N, obs_dim)."""
        s = np.asarray(states, dtype=np.float64)
        self.obs_mean.copy_(torch.as_tensor(s.mean(0), dtype=torch.float32))
        self.obs_std.copy_(torch.as_tensor(np.maximum(s.std(0), 1e-3), dtype=torch.float32))

    def _norm(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def clamped_log_std(self) -> torch.Tensor:
        return self.log_std.clamp(min=self.cfg.log_std_min)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """μ (N, A), log σ (A,), V (N,)."""
        x = self._norm(obs)
        return self.mean(x), self.clamped_log_std(), self.critic(x).squeeze(-1)

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """μ of normalised inputs: tanh-bounded to [−1, 1] or the raw layer (``A2CConfig.bound_mean``)."""
        u = self.actor(x)
        return torch.tanh(u) if self.cfg.bound_mean else u

    @torch.no_grad()
    def act(
        self, obs: np.ndarray, deterministic: bool, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """Actions in [−1, 1] for a batch of inputs (B, obs_dim): clip(μ) or a clipped sample."""
        device = self.obs_mean.device
        o = torch.as_tensor(np.asarray(obs, dtype=np.float32), device=device)
        mu = self.mean(self._norm(o))
        if not deterministic:
            noise = torch.randn(mu.shape, generator=generator, device="cpu").to(device)
            mu = mu + self.clamped_log_std().exp() * noise
        return mu.clamp(-1.0, 1.0).cpu().numpy().astype(np.float64)


class A2C:
    """The learner: an :class:`ActorCritic`, Adam, and the eq. (5) update with value warm-up."""

    def __init__(
        self, obs_dim: int, cfg: A2CConfig, device: str | torch.device = "cpu", seed: int = 0
    ) -> None:
        torch.manual_seed(seed)
        self.cfg = cfg
        self.device = torch.device(device)
        self.net = ActorCritic(obs_dim, cfg).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        self.updates = 0  # gradient updates done; the first cfg.warmup_iters are warm-up
        self.generator = torch.Generator().manual_seed(seed)

    @property
    def warming_up(self) -> bool:
        return self.updates < self.cfg.warmup_iters

    def weights(self) -> tuple[float, float, float]:
        """(α, β, ε) of eq. (5) for the next update."""
        if self.warming_up:
            return 1.0, 0.0, 0.0
        return self.cfg.alpha, self.cfg.beta, self.cfg.entropy

    def loss(self, batch: Transitions, alpha: float, beta: float, eps: float) -> Losses:
        """Eq. (2)-(5) on a batch; log π and V recomputed under the current networks."""
        s = torch.as_tensor(batch.states, dtype=torch.float32, device=self.device)
        a = torch.as_tensor(batch.actions, dtype=torch.float32, device=self.device)
        ret = torch.as_tensor(batch.returns, dtype=torch.float32, device=self.device)
        mu, log_std, v = self.net(s)
        value_loss = ((ret - v) ** 2).mean()  # eq. (2), squared
        adv = (ret - v).detach()  # eq. (3): A ≈ R_t − V(s_t)
        if self.cfg.positive_advantage:
            adv = adv.clamp(min=0.0)
        logp = clipped_log_prob(mu, log_std, a)
        policy_loss = -(logp * adv).mean()  # eq. (4), descent raises log π where A > 0
        entropy = (log_std + 0.5 + _HALF_LOG_2PI).sum()  # Gaussian entropy (σ is state-free)
        total = alpha * value_loss + beta * policy_loss - eps * entropy  # eq. (5)
        return Losses(total, value_loss, policy_loss, entropy, adv.mean())

    def update(self, batch: Transitions) -> dict[str, float]:
        """One Adam step on eq. (5) with the current (α, β, ε); returns the logged terms."""
        alpha, beta, eps = self.weights()
        out = self.loss(batch, alpha, beta, eps)
        self.opt.zero_grad()
        out.total.backward()
        grad_norm = nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.grad_clip)
        self.opt.step()
        self.updates += 1
        return {
            "loss": float(out.total.detach()),
            "loss_value": float(out.value.detach()),
            "loss_policy": float(out.policy.detach()),
            "entropy": float(out.entropy.detach()),
            "grad_norm": float(grad_norm),
            "log_std": float(self.net.clamped_log_std().detach().mean()),
        }

    def policy(self, deterministic: bool = False) -> PolicyFn:
        """A numpy callable states (B, D) → actions (B, 3), as the rollouts expect."""
        return PolicyFn(self.net, deterministic, self.generator)

    def state_dict(self) -> dict:
        return {
            "net": self.net.state_dict(),
            "opt": self.opt.state_dict(),
            "updates": self.updates,
            "generator": self.generator.get_state(),
            "cfg": self.cfg.model_dump_json(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["net"])
        self.opt.load_state_dict(state["opt"])
        self.updates = int(state["updates"])
        self.generator.set_state(state["generator"])


class PolicyFn:
    """Callable wrapper of :meth:`ActorCritic.act` (picklable, no lambdas)."""

    def __init__(self, net: ActorCritic, deterministic: bool, generator: torch.Generator | None) -> None:
        self.net, self.deterministic, self.generator = net, deterministic, generator

    def __call__(self, states: np.ndarray) -> np.ndarray:
        return self.net.act(states, self.deterministic, self.generator)
