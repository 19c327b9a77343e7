"""The GP dynamics model D̂ (paper §3.1.2, eq. 6-8); imagined episodes through it: :mod:`april.model_env`.

The model is eq. (6), s_{t+1} = s_t + D(s_t, a_t) + w, for the gripper position only: input
x_t = (x, y, z, Δx, Δy, Δz) (position in metres and the action in [-1, 1]³), target the change
s_{t+1} − s_t of (x, y, z). Each of the three outputs is an independent exact GP (eq. 7) — one
gpytorch ``ExactGP`` with ``batch_shape=[3]`` — with an ARD kernel (RBF or Matérn 5/2,
``GPConfig.kernel``), a prior mean (``GPConfig.mean``), and hyper-parameters fitted by maximising
the exact marginal likelihood with Adam. Inputs and targets are z-scored per dimension.

Predictions (eq. 8) use a cache built once after fitting, so that a batch of 1,024 queries costs
about ten milliseconds on two cores (``april bench gp``): α = (K + σ²I)⁻¹(y − m(X)) for the mean (exact, Cholesky) and an
eigen-decomposition of K + σ²I for the variance, truncated to the leading eigenpairs whose
dropped share of k*ᵀ(K + σ²I)⁻¹k* at the training points is below ``GPConfig.var_tol`` of the
noise variance. Truncation can only over-estimate the variance (the dropped terms are ≥ 0). Training
runs in float64, predictions in float32 (the mean stays within ~1 µm of float64); the tests check
both against gpytorch's exact predictive distribution.

Departures from the paper, named:
- The GP models the gripper position only (the goal never moves), as the paper's §4.1 does.
- Sampling draws s_{t+1} = s_t + μ + σ·ε with independent ε per query and axis (the marginal of
  eq. 8 at each query), never a joint sample over many points (cubic in their number).
- The returned variance is that of an observation, σ²_D̂(x_*) + σ²_w: eq. (6) adds the system
  noise w to every transition.
- ``GPConfig.max_std`` (default none) truncates an imagined episode after a step whose
  predictive std (max over axes) exceeds it; the paper has no such stop.
- Hyper-parameters start from the least-squares line and maximise the marginal likelihood of a
  seeded subset of at most ``GPConfig.fit_points`` (400) transitions; the posterior conditions on
  all of them (up to ``max_points``). Far fewer Adam steps, the same held-out NLPD.

:func:`fit_gp` is a run's phase of that name: the model fitted (or read back) and saved.
"""

from __future__ import annotations

import copy
import json
import logging
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gpytorch
import numpy as np
import torch

from april.config import GPConfig, RunConfig
from april.metrics import GP_FIT_S, GP_NLL, PhaseProgress, Sink

if TYPE_CHECKING:
    from april.envs.dataset import Dataset

log = logging.getLogger(__name__)

_LOG_2PI = math.log(2.0 * math.pi)


def check_transitions(pos: Any, actions: Any, next_pos: Any) -> tuple[np.ndarray, ...]:
    """Validate (N,3) position, action and next-position arrays; return them as float64."""
    arrays = []
    for name, a in (("pos", pos), ("actions", actions), ("next_pos", next_pos)):
        arr = np.asarray(a, dtype=np.float64)
        if arr.ndim != 2 or arr.shape[1] != 3:
            raise ValueError(f"GP fit: {name} must have shape (N, 3), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            bad = int(np.sum(~np.isfinite(arr).all(axis=1)))
            raise ValueError(f"GP fit: {name} has {bad} rows with NaN or inf; drop them before fitting")
        arrays.append(arr)
    n = {a.shape[0] for a in arrays}
    if len(n) != 1:
        shapes = ", ".join(
            f"{k} {a.shape}" for k, a in zip(("pos", "actions", "next_pos"), arrays, strict=True)
        )
        raise ValueError(f"GP fit: pos, actions and next_pos must have the same N, got {shapes}")
    if arrays[0].shape[0] < 2:
        raise ValueError(f"GP fit: needs at least 2 transitions, got {arrays[0].shape[0]}; collect more data")
    return tuple(arrays)


def _check_query(pos: Any, actions: Any) -> tuple[np.ndarray, np.ndarray]:
    p, a = np.asarray(pos, dtype=np.float64), np.asarray(actions, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or a.shape != p.shape:
        raise ValueError(
            f"GP predict: pos and actions must both have shape (B, 3), got {p.shape} and {a.shape}"
        )
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(a))):
        raise ValueError("GP predict: pos and actions must be finite")
    return p, a


class _IndependentGP(gpytorch.models.ExactGP):
    """Three independent exact GPs in one batch (eq. 7): ``batch_shape=[3]``, ARD kernel."""

    def __init__(self, x: torch.Tensor, y: torch.Tensor, lik: gpytorch.likelihoods.Likelihood, cfg: GPConfig):
        super().__init__(x, y, lik)
        batch, d = torch.Size([y.shape[0]]), x.shape[-1]
        if cfg.mean == "linear":
            self.mean_module = gpytorch.means.LinearMean(d, batch_shape=batch)
        else:
            self.mean_module = gpytorch.means.ZeroMean(batch_shape=batch)
        if cfg.kernel == "rbf":
            base = gpytorch.kernels.RBFKernel(ard_num_dims=d, batch_shape=batch)
        else:
            base = gpytorch.kernels.MaternKernel(nu=2.5, ard_num_dims=d, batch_shape=batch)
        self.covar_module = gpytorch.kernels.ScaleKernel(base, batch_shape=batch)

    def forward(self, x: torch.Tensor) -> gpytorch.distributions.MultivariateNormal:
        return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))


@dataclass
class _Cache:
    """Everything a prediction needs, as float32 tensors (batch dim 0 = output axis).

    The kernel's exponent (RBF) or squared distance (Matérn) of queries zq = x/ℓ against training
    points z is one batched product: [zq, c·|zq|²] @ a + c0, with a = [z; 1] (or [−2z; 1]).
    """

    a: torch.Tensor  # (3, 7, N)
    c0: torch.Tensor  # (3, 1, N)
    zq_sq_coef: float  # −½ (RBF exponent) or 1 (Matérn squared distance)
    weights: torch.Tensor  # (3, N, 1 + r) [α | root]: α = (K + σ²I)⁻¹(y − m(X)), root = U_r Λ_r^{-1/2}
    inv_ls: torch.Tensor  # (3, 1, 6) 1 / lengthscale
    outputscale: torch.Tensor  # (3, 1, 1)
    noise: torch.Tensor  # (3, 1)
    mean_w: torch.Tensor  # (3, 6) linear prior mean weights (zeros for a zero mean)
    mean_b: torch.Tensor  # (3, 1)


_PRED_DTYPE = torch.float32  # predictions: mean within ~1 µm of float64 (tested), twice as fast
_MIN_EXPONENT = -60.0  # exp(−60) ≈ 1e-26: no float32 denormals (slow) in the kernel matrix


class GPDynamics:
    """D̂(x_t): an exact GP on (x, y, z, Δx, Δy, Δz) → Δ(x, y, z) with batched prediction and sampling."""

    def __init__(self, cfg: GPConfig | None = None, device: str = "cpu") -> None:
        self.cfg = cfg or GPConfig()
        self.device = torch.device(device)
        self.model: _IndependentGP | None = None
        self.likelihood: gpytorch.likelihoods.GaussianLikelihood | None = None
        self._cache: _Cache | None = None
        self._buf_k = self._buf_o = torch.zeros(0)
        self.x_mean = self.x_std = self.y_mean = self.y_std = np.zeros(0)
        self.train_loss: list[float] = []
        self.rank = 0

    # --- fitting ------------------------------------------------------------------------------
    @property
    def fitted(self) -> bool:
        return self._cache is not None

    @property
    def n_train(self) -> int:
        return 0 if self.model is None else int(self.model.train_inputs[0].shape[-2])

    def fit(self, pos: np.ndarray, actions: np.ndarray, next_pos: np.ndarray) -> GPDynamics:
        """Fit on N transitions (metres, actions in [-1,1]) by maximising the marginal likelihood."""
        p, a, p2 = check_transitions(pos, actions, next_pos)
        x, y = np.concatenate([p, a], axis=1), p2 - p
        if len(x) > self.cfg.max_points:  # exact GP: keep a seeded subset (cost is cubic in N)
            keep = np.sort(np.random.default_rng(0).choice(len(x), self.cfg.max_points, replace=False))
            log.info("GP fit: %d transitions, keeping %d (gp.max_points)", len(x), len(keep))
            x, y = x[keep], y[keep]
        self.x_mean, self.x_std = x.mean(0), _safe_std(x)
        self.y_mean, self.y_std = y.mean(0), _safe_std(y)
        tx = torch.as_tensor((x - self.x_mean) / self.x_std, dtype=torch.float64, device=self.device)
        ty = torch.as_tensor(
            ((y - self.y_mean) / self.y_std).T.copy(), dtype=torch.float64, device=self.device
        )
        # Hyper-parameters: maximise the exact marginal likelihood of (up to) fit_points transitions
        # (cost cubic in their number); the posterior then conditions on all of them (exact).
        sub = np.arange(len(x))
        if len(x) > self.cfg.fit_points:
            sub = np.sort(np.random.default_rng(1).choice(len(x), self.cfg.fit_points, replace=False))
        self._build(tx[sub], ty[:, sub])
        assert self.model is not None and self.likelihood is not None
        self._init_hypers(tx[sub], ty[:, sub])
        self.model.train()
        self.likelihood.train()
        opt = torch.optim.Adam(self.model.parameters(), lr=self.cfg.lr)  # includes the likelihood's noise
        mll = gpytorch.mlls.ExactMarginalLogLikelihood(self.likelihood, self.model)
        self.train_loss = []
        with gpytorch.settings.max_cholesky_size(self.cfg.max_points):
            for _ in range(self.cfg.train_iters):
                opt.zero_grad()
                loss = -mll(self.model(tx[sub]), ty[:, sub]).sum()  # sum over the 3 independent outputs
                loss.backward()
                opt.step()
                self.train_loss.append(float(loss.detach()))
        self.model.set_train_data(tx, ty, strict=False)
        self._make_cache()
        return self

    @torch.no_grad()
    def _init_hypers(self, tx: torch.Tensor, ty: torch.Tensor) -> None:
        """Start from the least-squares line (linear mean) and its residual variance: fewer Adam steps."""
        assert self.model is not None and self.likelihood is not None
        ones = torch.ones(tx.shape[0], 1, dtype=tx.dtype, device=tx.device)
        design = torch.cat([tx, ones], dim=1)
        coef = torch.linalg.lstsq(design, ty.T).solution  # (7, 3)
        resid = ty if self.cfg.mean == "zero" else ty - (design @ coef).T
        rv = resid.var(dim=1).clamp_min(1e-4)  # (3,)
        if isinstance(self.model.mean_module, gpytorch.means.LinearMean):
            self.model.mean_module.weights.copy_(coef[:-1].T.unsqueeze(-1))
            self.model.mean_module.bias.copy_(coef[-1].reshape(self.model.mean_module.bias.shape))
        self.model.covar_module.base_kernel.lengthscale = torch.full_like(
            self.model.covar_module.base_kernel.lengthscale, 2.0
        )
        self.model.covar_module.outputscale = rv
        self.likelihood.noise = (0.5 * rv).reshape(self.likelihood.noise.shape)

    @classmethod
    def from_dataset(cls, ds: Dataset, cfg: GPConfig | None = None, device: str = "cpu") -> GPDynamics:
        """Fit on the gripper positions (first three state columns) of an exploration dataset."""
        return cls(cfg, device).fit(ds.states[:, :3], ds.actions, ds.next_states[:, :3])

    def _build(self, tx: torch.Tensor, ty: torch.Tensor) -> None:
        self.likelihood = gpytorch.likelihoods.GaussianLikelihood(
            batch_shape=torch.Size([3]), noise_constraint=gpytorch.constraints.GreaterThan(1e-6)
        ).to(self.device, torch.float64)
        self.model = _IndependentGP(tx, ty, self.likelihood, self.cfg).to(self.device, torch.float64)

    @torch.no_grad()
    def _make_cache(self) -> None:
        """Precompute α and the truncated eigen-root of (K + σ²I)⁻¹ (see the module doc)."""
        assert self.model is not None and self.likelihood is not None
        self.model.eval()
        self.likelihood.eval()
        x, y = self.model.train_inputs[0], self.model.train_targets  # (N, 6), (3, N)
        ls = self.model.covar_module.base_kernel.lengthscale  # (3, 1, 6)
        osc = self.model.covar_module.outputscale.reshape(3, 1)
        noise = self.likelihood.noise.reshape(3, 1)
        z = x.unsqueeze(0) / ls
        k = osc.unsqueeze(-1) * self._kernel(_sqdist(z, z))
        lam, u = torch.linalg.eigh(k)  # K = U diag(λ) Uᵀ, ascending
        lam = lam.clamp_min(0.0)
        n = x.shape[0]
        # mean share of the quadratic form at training points carried by eigenpair i: λ²/(λ+σ²)/N
        share = lam**2 / (lam + noise) / n
        dropped = torch.cumsum(share, dim=-1) <= self.cfg.var_tol * noise  # ascending: the small ones first
        r = int(n - dropped.sum(-1).min())
        self.rank = r
        root = u[..., n - r :] / torch.sqrt(lam[..., n - r :] + noise).unsqueeze(-2)
        if isinstance(self.model.mean_module, gpytorch.means.LinearMean):
            w = self.model.mean_module.weights.squeeze(-1)  # (3, 6)
            b = self.model.mean_module.bias.reshape(3, 1)
        else:
            w, b = torch.zeros(3, x.shape[1], dtype=x.dtype), torch.zeros(3, 1, dtype=x.dtype)
        kn = k + noise.unsqueeze(-1) * torch.eye(n, dtype=x.dtype, device=x.device)
        resid = (y - (w @ x.T + b)).unsqueeze(-1)
        alpha = torch.cholesky_solve(resid, torch.linalg.cholesky(kn))
        z_sq = (z**2).sum(-1).unsqueeze(-2)  # (3, 1, N)
        ones = torch.ones_like(z_sq)
        if self.cfg.kernel == "rbf":  # exponent zq·z − |zq|²/2 − |z|²/2 + log s
            a, c0, coef = (
                torch.cat([z.transpose(-1, -2), ones], 1),
                torch.log(osc).unsqueeze(-1) - 0.5 * z_sq,
                -0.5,
            )
        else:  # squared distance |zq|² − 2 zq·z + |z|²
            a, c0, coef = torch.cat([-2.0 * z.transpose(-1, -2), ones], 1), z_sq, 1.0

        def f32(t: torch.Tensor) -> torch.Tensor:
            return t.to(_PRED_DTYPE).contiguous()

        self._cache = _Cache(
            a=f32(a),
            c0=f32(c0),
            zq_sq_coef=coef,
            weights=f32(torch.cat([alpha, root], dim=-1)),
            inv_ls=f32(1.0 / ls),
            outputscale=f32(osc.unsqueeze(-1)),
            noise=f32(noise),
            mean_w=f32(w),
            mean_b=f32(b),
        )
        self._buf_k = torch.zeros(0, dtype=_PRED_DTYPE, device=self.device)
        self._buf_o = torch.zeros(0, dtype=_PRED_DTYPE, device=self.device)
        log.info("GP cache: N=%d, variance rank %d, noise std %s", n, r, noise.sqrt().flatten().tolist())

    def _kernel(self, d2: torch.Tensor) -> torch.Tensor:
        """Unit-scale ARD kernel of squared scaled distances (gpytorch's RBF or Matérn ν=5/2)."""
        if self.cfg.kernel == "rbf":
            return torch.exp(-0.5 * d2)
        d = torch.sqrt(d2)
        return (1.0 + math.sqrt(5.0) * d + (5.0 / 3.0) * d2) * torch.exp(-math.sqrt(5.0) * d)

    # --- prediction (eq. 8) -------------------------------------------------------------------
    @torch.no_grad()
    def predict_normalised(self, xn: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean (3, B) and observation variance (3, B) for normalised inputs xn (B, 6)."""
        c = self._cache
        if c is None:
            raise RuntimeError("GPDynamics: call fit() (or load()) before predicting")
        xn = xn.to(_PRED_DTYPE)
        nb, n, w = xn.shape[0], c.a.shape[-1], c.weights.shape[-1]
        ks, out = self._buffer("_buf_k", (3, nb, n)), self._buffer("_buf_o", (3, nb, w))
        zq = xn.unsqueeze(0) * c.inv_ls  # (3, B, 6)
        zq_aug = torch.cat([zq, c.zq_sq_coef * (zq**2).sum(-1, keepdim=True)], dim=-1)
        # One 2-D product per output, not bmm: bmm splits its 3 batches over threads even for a
        # single query, and on a busy machine a descheduled thread then stalls it for a time slice.
        for i in range(3):
            torch.addmm(c.c0[i], zq_aug[i], c.a[i], out=ks[i])
        if self.cfg.kernel == "rbf":
            ks.clamp_min_(_MIN_EXPONENT).exp_()
        else:
            ks.copy_(c.outputscale * self._kernel(ks.clamp_min_(0.0)))
        for i in range(3):  # (B, 1 + r): k*ᵀα and k*ᵀ root
            torch.mm(ks[i], c.weights[i], out=out[i])
        mean = out[..., 0] + c.mean_w @ xn.T + c.mean_b
        q = torch.linalg.vector_norm(out[..., 1:], dim=-1) ** 2  # k*ᵀ (K + σ²I)⁻¹ k*
        var = (c.outputscale.squeeze(-1) - q).clamp_min_(0.0) + c.noise
        return mean.double(), var.double()

    def _buffer(self, name: str, shape: tuple[int, int, int]) -> torch.Tensor:
        """A contiguous (3, B, ·) view of a reused flat buffer (no large allocation per step)."""
        size = shape[0] * shape[1] * shape[2]
        buf = getattr(self, name)
        if buf.numel() < size:
            buf = torch.empty(max(size, 2 * buf.numel()), dtype=_PRED_DTYPE, device=self.device)
            setattr(self, name, buf)
        return buf[:size].view(shape)

    def predict(self, pos: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predictive mean of Δpos (B,3) in metres and its observation variance (B,3) in m² (eq. 8)."""
        if not self.fitted:
            raise RuntimeError("GPDynamics: call fit() (or load()) before predicting")
        p, a = _check_query(pos, actions)
        xn = (np.concatenate([p, a], axis=1) - self.x_mean) / self.x_std
        mean, var = self.predict_normalised(torch.as_tensor(xn, dtype=torch.float64, device=self.device))
        mean_np, var_np = mean.T.cpu().numpy(), var.T.cpu().numpy()
        return mean_np * self.y_std + self.y_mean, var_np * self.y_std**2

    def sample_next(
        self, pos: np.ndarray, actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """s_{t+1} = s_t + μ + σ·ε per query (eq. 6, 8); returns next positions and σ (B,3) m.

        With ``GPConfig.sample`` False the mean is returned (ε = 0). ε comes from ``rng``, so
        a seeded generator reproduces the samples.
        """
        mean, var = self.predict(pos, actions)
        std = np.sqrt(var)
        nxt = np.asarray(pos, dtype=np.float64) + mean
        if self.cfg.sample:
            nxt = nxt + std * rng.standard_normal(mean.shape)
        return nxt, std

    def exact_predict(self, pos: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """gpytorch's own exact predictive distribution (no cache): the reference for tests."""
        p, a = _check_query(pos, actions)
        if self.model is None or self.likelihood is None:
            raise RuntimeError("GPDynamics: call fit() (or load()) before predicting")
        xn = (np.concatenate([p, a], axis=1) - self.x_mean) / self.x_std
        tx = torch.as_tensor(xn, dtype=torch.float64, device=self.device)
        with torch.no_grad():
            out = self.likelihood(self.model(tx))
        return (
            out.mean.T.cpu().numpy() * self.y_std + self.y_mean,
            out.variance.T.cpu().numpy() * self.y_std**2,
        )

    def replace(self, **updates: Any) -> GPDynamics:
        """The same fitted model with prediction-time settings changed (``sample``, ``max_std``)."""
        bad = set(updates) - {"sample", "max_std"}
        if bad:
            raise ValueError(
                f"GPDynamics.replace: only sample and max_std can change after fit, got {sorted(bad)}"
            )
        other = copy.copy(self)
        other.cfg = self.cfg.model_copy(update=updates)
        other._buf_k, other._buf_o = torch.zeros(0), torch.zeros(0)  # its own prediction buffers
        return other

    # --- persistence --------------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write state dict, training data, normalisers and config to one torch file (a run artifact)."""
        if self.model is None or self.likelihood is None:
            raise RuntimeError("GPDynamics.save: nothing to save; call fit() first")
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        blob = {
            "model": self.model.state_dict(),
            "likelihood": self.likelihood.state_dict(),
            "train_x": self.model.train_inputs[0].cpu(),
            "train_y": self.model.train_targets.cpu(),
            "norm": {k: torch.as_tensor(getattr(self, k)) for k in ("x_mean", "x_std", "y_mean", "y_std")},
            "cfg": self.cfg.model_dump_json(),
        }
        torch.save(blob, p)
        return p

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu") -> GPDynamics:
        """Rebuild a fitted model written by :meth:`save`."""
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"GPDynamics.load: no such file {p}")
        blob = torch.load(p, map_location=device, weights_only=True)
        gp = cls(GPConfig.model_validate(json.loads(blob["cfg"])), device)
        for k, v in blob["norm"].items():
            setattr(gp, k, v.numpy())
        gp._build(blob["train_x"].to(gp.device), blob["train_y"].to(gp.device))
        assert gp.model is not None and gp.likelihood is not None
        gp.model.load_state_dict(blob["model"])
        gp.likelihood.load_state_dict(blob["likelihood"])
        gp._make_cache()
        return gp


class LinearDynamics:
    """The baseline: Δpos = W·(x, y, z, Δx, Δy, Δz, 1) by least squares, homoscedastic Gaussian noise."""

    def __init__(self) -> None:
        self.w = np.zeros((7, 3))
        self.var = np.ones(3)

    def fit(self, pos: np.ndarray, actions: np.ndarray, next_pos: np.ndarray) -> LinearDynamics:
        p, a, p2 = check_transitions(pos, actions, next_pos)
        x = np.concatenate([p, a, np.ones((len(p), 1))], axis=1)
        self.w, *_ = np.linalg.lstsq(x, p2 - p, rcond=None)
        self.var = np.maximum(np.mean((x @ self.w - (p2 - p)) ** 2, axis=0), 1e-12)
        return self

    def predict(self, pos: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p, a = _check_query(pos, actions)
        x = np.concatenate([p, a, np.ones((len(p), 1))], axis=1)
        return x @ self.w, np.broadcast_to(self.var, (len(p), 3)).copy()


def gaussian_nlpd(
    model: GPDynamics | LinearDynamics, pos: np.ndarray, actions: np.ndarray, next_pos: np.ndarray
) -> float:
    """Negative log predictive density of the observed Δpos, nats per transition (summed over axes)."""
    p, a, p2 = check_transitions(pos, actions, next_pos)
    mean, var = model.predict(p, a)
    return float(np.mean(np.sum(0.5 * (_LOG_2PI + np.log(var)) + 0.5 * (p2 - p - mean) ** 2 / var, axis=1)))


def rmse(
    model: GPDynamics | LinearDynamics, pos: np.ndarray, actions: np.ndarray, next_pos: np.ndarray
) -> float:
    """Root mean squared error of the predicted Δpos in metres, over all axes and transitions."""
    p, a, p2 = check_transitions(pos, actions, next_pos)
    return float(np.sqrt(np.mean((model.predict(p, a)[0] - (p2 - p)) ** 2)))


def _safe_std(a: np.ndarray) -> np.ndarray:
    s = a.std(0)
    return np.where(s > 1e-12, s, 1.0)


def _sqdist(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    d2 = (a**2).sum(-1, keepdim=True) + (b**2).sum(-1).unsqueeze(-2) - 2.0 * a @ b.transpose(-1, -2)
    return d2.clamp_min(0.0)


# --- a run's fit_gp phase (april.pipeline.run) ----------------------------------------------------


def fit_gp(
    cfg: RunConfig,
    wanted: bool,
    ds: Dataset,
    sink: Sink,
    progress: PhaseProgress,
    path: Path,
    device: str,
    reuse: bool,
) -> GPDynamics | None:
    """Phase ``fit_gp``: D̂ (eq. 6-8) on ``ds``'s transitions, fitted and saved to ``path`` (or, with
    ``reuse``, read back from it); None where the run imagines nothing (not ``wanted``:
    ``use_gp=False``, or a latent input without semantic dims)."""
    if not wanted:
        why = "use_gp=false" if not cfg.use_gp else "no GP episodes for this input"
        progress(0.0, f"skipped ({why})")
        return None
    progress(0.0, f"GP on {len(ds)} transitions")
    if reuse and path.exists():
        gp = GPDynamics.load(path, device=device)
    else:
        t = time.perf_counter()
        gp = GPDynamics.from_dataset(ds, cfg.gp, device=device)
        sink.metric(GP_FIT_S, time.perf_counter() - t, 0)
        if gp.train_loss:
            sink.metric(GP_NLL, gp.train_loss[-1], 0)
        gp.save(path)
    sink.artifact(path.name, path)
    return gp
