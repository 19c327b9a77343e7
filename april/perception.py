"""The auto-perceptive network (paper §3.2): a conv auto-encoder whose first m latent dims are s̄.

φ_enc: O → S ⊂ ℝⁿ and φ_dec: S → O, trained on L_VP = L_r + ω·L_c (eq. 11) with the pixel-wise
L1 reconstruction loss L_r = |o_t − ô_t| (eq. 9) and the conditioning loss L_c = |s_t^{1:m} − s̄_t|
(eq. 10). The three cases of §3.2: m = n, ω > 0 (fully semantic), m < n, ω > 0 (partially
semantic, n − m auxiliary dims driven by L_r alone) and ω = 0 (unconditioned, as Lange & Riedmiller).

Departures from the paper, each a config field (:class:`april.config.PerceptionConfig`):

- Both losses are means (over pixels and channels, and over the m dims), not sums; the paper does
  not say which reduction it uses.
- The semantic targets are normalised per dim (training mean and std); the normaliser is saved
  with the model, and :meth:`PerceptionModel.encode` / :meth:`PerceptionModel.decode` speak metres.
  With m < 6, the first m components of s̄ condition the first m latent dims.
- Architecture (the paper gives none): stride-2 conv layers ``channels`` with GroupNorm and SiLU,
  two coordinate channels (CoordConv) at the input, and a spatial soft-argmax (Finn et al., the
  paper's [13]) of the 16×16 map beside the flattened bottom features, then an MLP to ℝⁿ. The
  decoder mirrors it with transposed convs and coordinate channels at every level.
- Images are normalised by the training frames' mean image ō (the camera is fixed): the encoder
  sees o_t − ō, the decoder predicts logits around ō. Together with the soft-argmax this is what
  places the goal sphere (a few pixels) to about 2 cm (``april bench perception``).
- Where 0 < m < n, the n − m free dims are soft-argmax keypoints of learnt 1×1 maps of o − ō
  (``perception.free_keypoints``) and the box's pixels weigh 1 + ``perception.box_weight`` in L_r:
  the recipe under which the free dims hold the box (issue 33, docs/design.md).
- Adam with a one-cycle learning-rate schedule.
- ``recon_loss = "bce"`` (off by default, so L_r stays eq. 9) swaps the L1 for the per-pixel
  binary cross-entropy: it is the loss under which the (8,6) encoder's two free dims start to hold
  the box (docs/results.md, Table 3).
"""

from __future__ import annotations

import copy
import io
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from april.config import PerceptionConfig, image_size_problem
from april.decoder_checks import BOX_BLUE_MIN, BOX_BLUE_RATIO
from april.files import written_whole
from april.metrics import (
    PERC_ERR_PREFIX,
    PERC_LOSS,
    PERC_LOSS_COND,
    PERC_LOSS_RECON,
    SEMANTIC_NAMES,
    NullSink,
    PhaseProgress,
    Sink,
)

log = logging.getLogger(__name__)
ARTIFACT_MODEL = "perception.pt"
ARTIFACT_RECONSTRUCTIONS = "reconstructions.png"


def _coords(batch: int, size: int, device: torch.device) -> torch.Tensor:
    """(B, 2, S, S) x/y coordinate channels in [-1, 1] (CoordConv)."""
    lin = torch.linspace(-1.0, 1.0, size, device=device)
    yy, xx = torch.meshgrid(lin, lin, indexing="ij")
    return torch.stack([xx, yy]).expand(batch, 2, size, size)


class SpatialSoftArgmax(nn.Module):
    """Per channel, the expected (x, y) under a softmax over the feature map (Finn et al. [13])."""

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.log_temperature = nn.Parameter(torch.zeros(channels))

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        b, c, h, w = feat.shape
        logits = feat.flatten(2) / self.log_temperature.exp()[None, :, None]
        p = torch.softmax(logits, dim=-1)  # (B, C, H*W)
        grid = _coords(1, h, feat.device)[0].flatten(1)  # (2, H*W); square maps
        return torch.einsum("bcp,dp->bcd", p, grid).flatten(1)  # (B, 2C)


def _norm(cfg: PerceptionConfig, channels: int) -> nn.Module:
    return nn.GroupNorm(min(8, channels), channels) if cfg.group_norm else nn.Identity()


class AutoEncoder(nn.Module):
    """φ_enc and φ_dec; the latent's first m dims are in normalised s̄ units."""

    def __init__(self, cfg: PerceptionConfig, image_size: int, channels: int = 3) -> None:
        super().__init__()
        n_down = len(cfg.channels)
        why = image_size_problem(image_size, cfg.channels)  # a RunConfig never passes one (its validator)
        if why is not None:
            raise ValueError(why)
        self.cfg = cfg
        self.image_size = image_size
        self.channels = channels  # 3 per camera view (env.camera.extra_azimuths)
        self.bottom = image_size // 2**n_down
        extra = 2 if cfg.coord_channels else 0
        k, pad = cfg.kernel, cfg.kernel // 2
        layers: list[nn.Module] = []
        c_in = channels + extra
        for c in cfg.channels:
            layers += [nn.Conv2d(c_in, c, k, stride=2, padding=pad), _norm(cfg, c), nn.SiLU()]
            c_in = c
        self.enc_conv = nn.Sequential(*layers)
        # Soft-argmax on the map of layer `softmax_level`: fine enough to place a few-pixel goal.
        self.kp_level = min(cfg.softmax_level, n_down - 1)
        self.keypoints = SpatialSoftArgmax(cfg.channels[self.kp_level]) if cfg.spatial_softmax else None
        flat = cfg.channels[-1] * self.bottom**2 + (
            2 * cfg.channels[self.kp_level] if cfg.spatial_softmax else 0
        )
        # free_keypoints: the n − m free dims are the (x, y) of soft-argmax keypoints of learnt 1×1
        # maps of the encoder's input (o − ō and the coordinate channels: the static scene is 0 there,
        # so a map that fires on one colour puts its mass on that object; read from the 16×16 features
        # instead, the mass stayed on the background and the keypoint barely moved: docs/design.md)
        self.free = cfg.n - cfg.m if cfg.free_keypoints and box_recipe(cfg) else 0
        if self.free:
            k = (self.free + 1) // 2
            self.free_maps = nn.Conv2d(channels + extra, k, 1)
            self.free_points = SpatialSoftArgmax(k)
        self.enc_head = nn.Sequential(
            nn.Linear(flat, cfg.hidden), nn.SiLU(), nn.Linear(cfg.hidden, cfg.n - self.free)
        )
        rev = list(reversed(cfg.channels))
        self.dec_fc = nn.Sequential(
            nn.Linear(cfg.n, cfg.hidden), nn.SiLU(), nn.Linear(cfg.hidden, rev[0] * self.bottom**2)
        )
        # Decoder: mirror of the encoder; each level upsamples ×2 (transposed conv, kernel 4); the
        # last level goes straight to RGB, so nothing but one cheap op runs at full resolution.
        self.dec_up = nn.ModuleList()
        for i, c in enumerate(rev):
            last = i + 1 == len(rev)
            c_out = channels if last else rev[i + 1]
            conv = nn.ConvTranspose2d(c + extra, c_out, 4, stride=2, padding=1)
            self.dec_up.append(conv if last else nn.Sequential(conv, _norm(cfg, c_out), nn.SiLU()))
        # The training frames' mean image (set by train_perception, saved in the state dict): the
        # encoder sees o_t − ō (what moves: arm and goal), the decoder predicts logits around ō.
        self.register_buffer("mean_image", torch.full((channels, image_size, image_size), 0.5))

    def _with_coords(self, x: torch.Tensor) -> torch.Tensor:
        if not self.cfg.coord_channels:
            return x
        return torch.cat([x, _coords(x.shape[0], x.shape[-1], x.device)], dim=1)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """φ_enc: (B, C, H, W) in [0, 1] → (B, n)."""
        h = self._with_coords(x - self.mean_image if self.cfg.mean_image else x)
        kp = free = None
        if self.free:
            free = FREE_KEYPOINT_SCALE * self.free_points(self.free_maps(h))[:, : self.free]
        for i, layer in enumerate(self.enc_conv):
            h = layer(h)
            if self.keypoints is not None and i == 3 * self.kp_level + 2:
                kp = self.keypoints(h)
        feats = [h.flatten(1)] if kp is None else [h.flatten(1), kp]
        z = self.enc_head(torch.cat(feats, dim=1))
        return z if free is None else torch.cat([z, free], dim=1)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """φ_dec: (B, n) → (B, C, H, W) in [0, 1]."""
        h = self.dec_fc(z).view(z.shape[0], -1, self.bottom, self.bottom)
        for up in self.dec_up:
            h = up(self._with_coords(h))
        if self.cfg.mean_image:
            h = h + torch.logit(self.mean_image.clamp(0.01, 0.99))
        return torch.sigmoid(h)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.encode(x)
        return z, self.decode(z)


FREE_KEYPOINT_SCALE = 3.0  # a keypoint's [-1, 1] image coordinate, spread about as a normalised s̄ dim's
DRAW_EPOCH_COST = (
    0.75  # a drawing-decoder epoch's time in fit epochs (the decoder is most of a step; latents once)
)
PROGRESS_EVERY_S = (
    1.0  # the fit reports its progress at most this often within an epoch (issue 36: 6-8 s epochs)
)
SALIENT_SCALE = 0.1  # |o − ō| (max over a view's channels) at which a pixel gets the whole extra weight
GOAL_RED_MARGIN = (
    60 / 255
)  # a goal-coloured pixel: red above both other channels by this (april.decoder_checks)


def _red(views: torch.Tensor) -> torch.Tensor:
    """(B, V, 3, H, W) → (B, V, 1, H, W) bool: goal-coloured pixels (:mod:`april.decoder_checks`)."""
    return views[:, :, 0:1] - torch.maximum(views[:, :, 1:2], views[:, :, 2:3]) > GOAL_RED_MARGIN


def _blue(views: torch.Tensor) -> torch.Tensor:
    """(B, V, 3, H, W) → (B, V, 1, H, W) bool: box-coloured pixels (:func:`april.decoder_checks.box_mask`)."""
    b = views[:, :, 2:3]
    bright = b >= BOX_BLUE_MIN / 255
    return bright & (b >= BOX_BLUE_RATIO * torch.maximum(views[:, :, 0:1], views[:, :, 1:2]))


def pixel_weights(
    x: torch.Tensor,
    mean_image: torch.Tensor,
    strength: float,
    goal_strength: float = 0.0,
    x_hat: torch.Tensor | None = None,
    box_strength: float = 0.0,
) -> torch.Tensor | None:
    """(B, C, H, W) per-pixel weights of L_r (``perception.recon_weight`` / ``goal_weight``), None when
    both are 0 (eq. 9's plain mean): 1, plus ``strength`` · min(|o − ō| / 0.1, 1) for pixels that
    differ from the training frames' mean image (what moves: the arm, the goal, the box), plus
    ``goal_strength`` on the goal sphere's pixels — the scene's only red (:mod:`april.decoder_checks`;
    a mask that is free on frames we render) in the input, or in the reconstruction ``x_hat`` (a red
    drawn where there is none costs as much as one left out), plus ``box_strength`` on the box's pixels
    (``perception.box_weight``: the scene's only saturated blue, :func:`april.decoder_checks.box_mask`,
    in the input or ``x_hat``) — counted only in a batch whose inputs show a box, so on `reach` the
    loss stays eq. 9's plain mean to the bit. Each camera view is weighed on its own."""
    b, c, h, w = x.shape
    views = x.view(b, c // 3, 3, h, w)
    box = None
    if box_strength > 0:
        box = _blue(views)
        if not bool(box.any()):
            box = None
        elif x_hat is not None:
            box = box | _blue(x_hat.detach().view(b, c // 3, 3, h, w))
    if strength <= 0 and goal_strength <= 0 and box is None:
        return None
    weight = torch.ones(b, c // 3, 1, h, w, dtype=x.dtype, device=x.device)
    if strength > 0:
        d = (views - mean_image.view(1, c // 3, 3, h, w)).abs().amax(dim=2, keepdim=True)
        weight = weight + strength * (d / SALIENT_SCALE).clamp(max=1.0)
    if goal_strength > 0:
        red = _red(views)
        if x_hat is not None:
            red = red | _red(x_hat.detach().view(b, c // 3, 3, h, w))
        weight = weight + goal_strength * red.to(x.dtype)
    if box is not None:
        weight = weight + box_strength * box.to(x.dtype)
    return weight.expand(b, c // 3, 3, h, w).reshape(b, c, h, w)


def vp_losses(
    x: torch.Tensor,
    x_hat: torch.Tensor,
    z: torch.Tensor,
    s_norm: torch.Tensor,
    m: int,
    omega: float,
    recon: str = "l1",
    weight: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_VP, L_r, L_c): eq. (9) L_r = mean|o − ô|, eq. (10) L_c = mean|s^{1:m} − s̄|, eq. (11).

    ``recon="bce"`` (``perception.recon_loss``) makes L_r the mean per-pixel binary cross-entropy.
    ``weight`` (B, C, H, W) (:func:`pixel_weights`) makes L_r the weighted mean over pixels (the same
    scale as the plain mean, so ω keeps its meaning)."""
    if recon == "l1":
        per_pixel = (x - x_hat).abs()  # eq. (9)
    elif recon == "bce":
        per_pixel = nn.functional.binary_cross_entropy(x_hat.clamp(1e-4, 1.0 - 1e-4), x, reduction="none")
    else:
        raise ValueError(f"perception.recon_loss: unknown loss {recon!r}; allowed: l1, bce")
    if weight is None:
        l_r = per_pixel.mean()
    else:
        l_r = (per_pixel * weight).sum() / weight.sum()
    l_c = (z[:, :m] - s_norm[:, :m]).abs().mean() if m > 0 else z.new_zeros(())  # eq. (10)
    return l_r + omega * l_c, l_r, l_c  # eq. (11)


def box_recipe(cfg: PerceptionConfig) -> bool:
    """Where the box recipe (``free_keypoints``, ``box_weight``) acts: §3.2's second case, 0 < m < n,
    free dims beside conditioned ones; with ``perception.unconditioned_box`` also m = 0 (every dim
    free). m = n has no free dim to hold the box."""
    return 0 < cfg.m < cfg.n or (cfg.m == 0 and cfg.unconditioned_box)


def box_weight(cfg: PerceptionConfig) -> float:
    """The extra L_r weight of the box's pixels this fit uses: ``perception.box_weight`` where the
    latent has free dims to hold the box (:func:`box_recipe`), else 0: the semantic dims hold no box,
    and an unconditioned latent (m = 0) stays Lange & Riedmiller's plain auto-encoder unless
    ``perception.unconditioned_box`` says otherwise."""
    return cfg.box_weight if box_recipe(cfg) else 0.0


def step_loss(
    net: AutoEncoder, x: torch.Tensor, s_norm: torch.Tensor, cfg: PerceptionConfig
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_VP, L_r, L_c) of one batch, to backpropagate. With pixel weights and
    ``weights_decoder_only``, L_VP = L_r^plain + L_r^weighted + ω·L_c where the plain mean reaches
    the encoder only (through a decoder it cannot change) and the weighted one the decoder only
    (from a latent it cannot move): the encoder's gradient is the unweighted loss's, the decoder's the
    weighted loss's. The L_r returned is the weighted one."""
    m, omega, box = cfg.m, cfg.omega, box_weight(cfg)
    if not (cfg.weights_decoder_only and (cfg.recon_weight > 0 or cfg.goal_weight > 0 or box > 0)):
        z, x_hat = net(x)
        w = pixel_weights(x, net.mean_image, cfg.recon_weight, cfg.goal_weight, x_hat, box)
        return vp_losses(x, x_hat, z, s_norm, m, omega, cfg.recon_loss, w)
    z = net.encode(x)
    decoder = _decoder_params(net)
    for prm in decoder:
        prm.requires_grad_(False)
    try:
        x_plain = net.decode(z)
    finally:
        for prm in decoder:
            prm.requires_grad_(True)
    _, l_plain, l_c = vp_losses(x, x_plain, z, s_norm, m, omega, cfg.recon_loss)
    x_hat = net.decode(z.detach())
    w = pixel_weights(x, net.mean_image, cfg.recon_weight, cfg.goal_weight, x_hat, box)
    _, l_r, _ = vp_losses(x, x_hat, z, s_norm, m, omega, cfg.recon_loss, w)
    return l_plain + l_r + omega * l_c, l_r, l_c


def _draw_loss(drawer: AutoEncoder, x: torch.Tensor, z: torch.Tensor, cfg: PerceptionConfig) -> torch.Tensor:
    """The drawing decoder's L_r: its reconstruction of ``x`` from ``z`` under the draw pixel weights."""
    x_hat = drawer.decode(z)
    box = box_weight(cfg)
    w = pixel_weights(x, drawer.mean_image, cfg.draw_recon_weight, cfg.draw_goal_weight, x_hat, box)
    return vp_losses(x, x_hat, z, z, 0, 0.0, cfg.recon_loss, w)[1]


def to_tensor(images: np.ndarray, device: torch.device | str = "cpu") -> torch.Tensor:
    """(B, H, W, 3) uint8 → (B, 3, H, W) float in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(images)).to(device).permute(0, 3, 1, 2).float() / 255.0


def to_images(x: torch.Tensor) -> np.ndarray:
    """(B, 3, H, W) in [0, 1] → (B, H, W, 3) uint8."""
    return (x.clamp(0, 1) * 255.0 + 0.5).to(torch.uint8).permute(0, 2, 3, 1).cpu().numpy()


class PerceptionModel:
    """A trained auto-encoder with its normaliser: encode images to latents in metres and back.

    The first m latent dims are s̄'s first m components in metres; the others are in the network's
    own units (see ``latent_mean`` / ``latent_std`` for their spread over the training frames).
    """

    def __init__(
        self,
        net: AutoEncoder,
        s_mean: np.ndarray,
        s_std: np.ndarray,
        semantic_range: np.ndarray,
        latent_mean: np.ndarray,
        latent_std: np.ndarray,
    ) -> None:
        self.net = net.eval()
        self.cfg: PerceptionConfig = net.cfg
        self.n, self.m = self.cfg.n, self.cfg.m
        self.image_size, self.channels = net.image_size, net.channels
        self.s_mean = np.asarray(s_mean, dtype=np.float64)  # (m,)
        self.s_std = np.asarray(s_std, dtype=np.float64)  # (m,)
        self.semantic_range = np.asarray(semantic_range, dtype=np.float64).reshape(self.m, 2)
        self.latent_mean = np.asarray(latent_mean, dtype=np.float64)
        self.latent_std = np.asarray(latent_std, dtype=np.float64)
        self.drawer: AutoEncoder | None = None  # the drawing decoder (fit_drawing_decoder), if fitted

    @property
    def device(self) -> torch.device:
        return next(self.net.parameters()).device

    def _to_metres(self, z: np.ndarray) -> np.ndarray:
        out = z.astype(np.float64).copy()
        out[:, : self.m] = out[:, : self.m] * self.s_std + self.s_mean
        return out

    def _from_metres(self, latents: np.ndarray) -> np.ndarray:
        z = np.array(latents, dtype=np.float64, copy=True).reshape(-1, self.n)
        z[:, : self.m] = (z[:, : self.m] - self.s_mean) / self.s_std
        return z

    @torch.inference_mode()
    def encode(self, images: np.ndarray, batch: int = 256) -> np.ndarray:
        """φ_enc: (B, H, W, C) uint8 → (B, n); first m dims in metres (s̄ units). C = 3 per view."""
        imgs = np.asarray(images)
        if imgs.ndim == 3:
            return self.encode(imgs[None], batch)[0]
        if imgs.ndim != 4 or imgs.shape[1:] != (self.image_size, self.image_size, self.channels):
            raise ValueError(
                f"encode: images must be (B, {self.image_size}, {self.image_size}, {self.channels}) uint8, "
                f"got {imgs.shape}"
            )
        return self._to_metres(self._latents(imgs, batch))

    @torch.inference_mode()
    def _latents(self, imgs: np.ndarray, batch: int = 256) -> np.ndarray:
        """φ_enc in the network's own units, (B, n) float32 (``encode`` converts to metres)."""
        if self.net.training:
            self.net.eval()
        out = [
            self.net.encode(to_tensor(imgs[i : i + batch], self.device)).cpu().numpy()
            for i in range(0, len(imgs), batch)
        ]
        return np.concatenate(out) if out else np.zeros((0, self.n), dtype=np.float32)

    @torch.inference_mode()
    def decode(self, latents: np.ndarray, batch: int = 256, *, drawn: bool = True) -> np.ndarray:
        """φ_dec: (B, n) in the units ``encode`` returns → (B, H, W, C) uint8. With a drawing decoder
        (``perception.draw_epochs``) that one, unless ``drawn=False``: then the fit's own."""
        lat = np.asarray(latents, dtype=np.float64)
        if lat.ndim == 1:
            return self.decode(lat[None], batch, drawn=drawn)[0]
        if lat.ndim != 2 or lat.shape[1] != self.n:
            raise ValueError(f"decode: latents must be (B, {self.n}), got {lat.shape}")
        z = torch.as_tensor(self._from_metres(lat), dtype=torch.float32, device=self.device)
        net = self.drawer if drawn and self.drawer is not None else self.net
        net.eval()
        return np.concatenate([to_images(net.decode(z[i : i + batch])) for i in range(0, len(z), batch)])

    def save(self, path: str | Path) -> Path:
        """Write ``path`` whole or not at all (a temporary file moved into place)."""
        p = Path(path)
        with written_whole(p) as tmp:
            torch.save(
                {
                    "config": self.cfg.model_dump_json(),
                    "image_size": self.image_size,
                    "channels": self.channels,
                    "state_dict": {k: v.cpu() for k, v in self.net.state_dict().items()},
                    "s_mean": self.s_mean.tolist(),
                    "s_std": self.s_std.tolist(),
                    "semantic_range": self.semantic_range.tolist(),
                    "latent_mean": self.latent_mean.tolist(),
                    "latent_std": self.latent_std.tolist(),
                    **({"draw_state_dict": _decoder_state(self.drawer)} if self.drawer is not None else {}),
                },
                tmp,
            )
        return p

    @classmethod
    def load(cls, path: str | Path, device: str = "cpu") -> PerceptionModel:
        blob = torch.load(Path(path), map_location=device, weights_only=True)
        cfg = PerceptionConfig.model_validate_json(blob["config"])
        net = AutoEncoder(cfg, int(blob["image_size"]), int(blob.get("channels", 3)))
        net.load_state_dict(blob["state_dict"])
        net.to(device)
        model = cls(
            net,
            blob["s_mean"],
            blob["s_std"],
            blob["semantic_range"],
            blob["latent_mean"],
            blob["latent_std"],
        )
        if "draw_state_dict" in blob:  # files from before issue 26's drawing decoder have none
            drawer = copy.deepcopy(net)
            drawer.load_state_dict({**net.state_dict(), **blob["draw_state_dict"]})
            model.drawer = drawer.eval()
        return model


def _decoder_params(net: AutoEncoder) -> list[nn.Parameter]:
    return [*net.dec_fc.parameters(), *net.dec_up.parameters()]


def _decoder_state(net: AutoEncoder) -> dict[str, torch.Tensor]:
    return {k: v.cpu() for k, v in net.state_dict().items() if k.startswith(("dec_fc.", "dec_up."))}


def fit_drawing_decoder(
    net: AutoEncoder,
    x_all: torch.Tensor,
    index: np.ndarray,
    z_train: np.ndarray,
    cfg: PerceptionConfig,
    seed: int,
    device: str | torch.device = "cpu",
    epochs: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> AutoEncoder:
    """The drawing decoder (``perception.draw_epochs``, issue 26): a copy of ``net`` whose decoder, started
    from the trained one, learns under pixel weights (:func:`pixel_weights`: ``draw_recon_weight`` on what
    moves, ``draw_goal_weight`` on the goal sphere's pixels) from ``z_train``, the latents of ``net``'s
    encoder for the frames ``x_all[index]`` (held fixed; :func:`_finish` computes them). ``net`` is not
    changed, and nothing here draws from torch's global generator (the order of frames comes from a
    generator of its own), so a run with it trains the same policy as a run without. ``x_all``
    (N, C, H, W) in [0, 1] on the CPU."""
    n_epochs = cfg.draw_epochs if epochs is None else epochs
    drawer = copy.deepcopy(net).to(device)
    for prm in drawer.parameters():
        prm.requires_grad_(False)
    params = _decoder_params(drawer)
    for prm in params:
        prm.requires_grad_(True)
    index = torch.as_tensor(np.asarray(index))
    z_all = torch.from_numpy(np.ascontiguousarray(z_train, dtype=np.float32))
    opt = torch.optim.Adam(params, lr=cfg.draw_lr)
    steps_per_epoch = max(1, math.ceil(len(index) / cfg.batch_size))
    sched = torch.optim.lr_scheduler.OneCycleLR(
        opt, max_lr=cfg.draw_lr, total_steps=max(1, n_epochs * steps_per_epoch), pct_start=0.15
    )
    rng = np.random.default_rng([seed, 26])
    drawer.train()
    for epoch in range(n_epochs):
        perm = torch.as_tensor(rng.permutation(len(index)))
        for i in range(0, len(perm), cfg.batch_size):
            idx = perm[i : i + cfg.batch_size]
            l_r = _draw_loss(drawer, x_all[index[idx]].to(device), z_all[idx].to(device), cfg)
            opt.zero_grad(set_to_none=True)
            l_r.backward()
            opt.step()
            sched.step()
        if progress is not None:
            progress(epoch + 1)
    return drawer.eval()


@dataclass
class _Split:
    train: np.ndarray
    val: np.ndarray


def _split(count: int, fraction: float, rng: np.random.Generator, groups: np.ndarray | None) -> _Split:
    """Held-out frames: whole groups (episodes) when given, else random frames."""
    if groups is None:
        perm = rng.permutation(count)
        k = max(1, int(round(fraction * count))) if fraction > 0 and count > 1 else 0
        return _Split(train=np.sort(perm[k:]), val=np.sort(perm[:k]))
    uniq = rng.permutation(np.unique(groups))
    k = max(1, int(round(fraction * len(uniq)))) if fraction > 0 and len(uniq) > 1 else 0
    val_mask = np.isin(groups, uniq[:k])
    return _Split(train=np.flatnonzero(~val_mask), val=np.flatnonzero(val_mask))


def reconstruction_grid(images: np.ndarray, recon: np.ndarray, path: str | Path, scale: int = 3) -> Path:
    """A PNG of rows (input | reconstruction), as the paper's Fig. 3 and Fig. 5; several camera views
    are drawn side by side (:func:`april.envs.render.tile_views`)."""
    from PIL import Image

    # Lazy on purpose: april.envs loads MuJoCo, which the network itself never needs.
    from april.envs.render import tile_views

    images, recon = tile_views(images), tile_views(recon)
    rows = [
        np.concatenate([a, np.full((a.shape[0], 2, 3), 255, np.uint8), b], axis=1)
        for a, b in zip(images, recon, strict=True)
    ]
    sep = np.full((2, rows[0].shape[1], 3), 255, np.uint8)
    grid = np.concatenate([x for r in rows for x in (r, sep)][:-1], axis=0)
    img = Image.fromarray(grid)
    img = img.resize((img.width * scale, img.height * scale), Image.NEAREST)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    img.save(buf, format="PNG")
    p.write_bytes(buf.getvalue())
    return p


def evaluate_perception(model: PerceptionModel, frames: np.ndarray, states: np.ndarray) -> dict[str, float]:
    """Mean absolute error (m) of each perceived semantic dim on these frames: {"x": .., ...}."""
    if model.m == 0 or len(frames) == 0:
        return {}
    z = model.encode(frames)
    err = np.abs(z[:, : model.m] - np.asarray(states)[:, : model.m]).mean(axis=0)
    return {SEMANTIC_NAMES[i]: float(err[i]) for i in range(model.m)}


def probe_r2(features: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Leave-one-out R² of a linear probe (least squares with a bias) from ``features`` (N, F) to each
    column of ``targets`` (N, K) or (N,): how much of the targets the features hold linearly, (K,).

    1 when the targets are an affine function of the features; about 0 (or below) when they hold
    nothing of them. Used to ask whether an encoding carries something s̄ does not (the box)."""
    x = np.c_[np.asarray(features, dtype=np.float64), np.ones(len(features))]
    y = np.asarray(targets, dtype=np.float64).reshape(len(x), -1)
    if len(x) <= x.shape[1] + 1:
        raise ValueError(f"probe_r2: {len(x)} samples cannot fit {x.shape[1]} coefficients; use more")
    # leave-one-out residuals of least squares without refitting: e_i / (1 − h_ii)
    pinv = np.linalg.pinv(x)
    resid = y - x @ (pinv @ y)
    hat = np.einsum("ij,ji->i", x, pinv)
    loo = resid / (1.0 - hat)[:, None]
    return 1.0 - (loo**2).sum(axis=0) / ((y - y.mean(axis=0)) ** 2).sum(axis=0)


def train_perception(
    frames: np.ndarray,
    states: np.ndarray,
    cfg: PerceptionConfig,
    sink: Sink | None = None,
    seed: int = 0,
    *,
    groups: np.ndarray | None = None,
    out_dir: str | Path | None = None,
    init: PerceptionModel | None = None,
    epochs: int | None = None,
    step_offset: int = 0,
    device: str = "cpu",
    progress: PhaseProgress | None = None,
) -> tuple[PerceptionModel, dict[str, Any]]:
    """Fit φ_enc, φ_dec on L_VP (eq. 11); report losses and held-out per-axis error in metres.

    ``frames`` (N, H, W, 3) uint8 and ``states`` (N, 6) s̄ (e.g. ``Dataset.perception_frames()``);
    ``groups`` (N,) keeps whole episodes out for validation. ``init`` fine-tunes a trained model
    (its normaliser is kept). Writes ``perception.pt`` and ``reconstructions.png`` to ``out_dir``
    and tells the sink about them. ``progress`` hears the fit's own fraction done (0-1, a drawing
    epoch weighted by its cost) with a message. Returns the model and a report dict.
    """
    sink = sink or NullSink()
    say = progress or (lambda fraction, message: None)
    frames = np.asarray(frames)
    states = np.asarray(states, dtype=np.float64)
    if (
        frames.ndim != 4
        or frames.shape[-1] % 3
        or frames.shape[-1] == 0
        or frames.shape[1] != frames.shape[2]
    ):
        raise ValueError(f"frames must be (N, S, S, 3 · views) uint8, got {frames.shape}")
    if len(states) != len(frames) or states.ndim != 2 or states.shape[1] < cfg.m:
        raise ValueError(f"states must be (N={len(frames)}, ≥{cfg.m}), got {states.shape}")
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    torch.manual_seed(seed)
    split = _split(len(frames), cfg.val_fraction, rng, groups)
    tr = split.train if len(split.train) else np.arange(len(frames))
    m = cfg.m
    if init is not None:
        if init.cfg.n != cfg.n or init.cfg.m != cfg.m or init.channels != frames.shape[-1]:
            raise ValueError(
                f"fine-tuning needs the same n, m and image channels (model {init.n}, {init.m}, "
                f"{init.channels}; config {cfg.n}, {cfg.m}, frames {frames.shape[-1]})"
            )
        net, s_mean, s_std = init.net, init.s_mean, init.s_std
    else:
        net = AutoEncoder(cfg, frames.shape[1], frames.shape[-1])
        net.mean_image.copy_(to_tensor(frames[tr[: min(len(tr), 2000)]]).mean(dim=0))
        s_mean = states[tr, :m].mean(axis=0)
        s_std = np.maximum(states[tr, :m].std(axis=0), 1e-3)
    net.to(device)
    s_norm_all = (states[:, :m] - s_mean) / s_std
    x_all = to_tensor(frames)  # float32 copy of the frames; 3000 64² frames ≈ 150 MB
    s_all = torch.as_tensor(s_norm_all, dtype=torch.float32)
    n_epochs = cfg.epochs if epochs is None else epochs
    draw_epochs = cfg.draw_epochs if epochs is None else min(cfg.draw_epochs, epochs)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    work = n_epochs + DRAW_EPOCH_COST * draw_epochs  # for the progress bar: a drawing epoch is cheaper
    steps_per_epoch = max(1, math.ceil(len(tr) / cfg.batch_size))
    total = max(1, n_epochs * steps_per_epoch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=cfg.lr, total_steps=total, pct_start=0.15)
    step = 0
    l_r_ep = l_c_ep = loss_ep = float("nan")
    net.train()
    reported = time.perf_counter()
    for epoch in range(n_epochs):
        perm = rng.permutation(tr)
        sums = np.zeros(3)
        for i in range(0, len(perm), cfg.batch_size):
            if time.perf_counter() - reported >= PROGRESS_EVERY_S:  # the bar moves within an epoch too
                reported = time.perf_counter()
                within = (epoch + i / len(perm)) / work
                say(
                    within, f"epoch {epoch + 1}/{n_epochs}, batch {i // cfg.batch_size + 1}/{steps_per_epoch}"
                )
            idx = torch.as_tensor(perm[i : i + cfg.batch_size])
            x, s = x_all[idx].to(device), s_all[idx].to(device)
            loss, l_r, l_c = step_loss(net, x, s, cfg)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            step += 1
            sums += (loss.item() * len(idx), l_r.item() * len(idx), l_c.item() * len(idx))
        loss_ep, l_r_ep, l_c_ep = (sums / len(perm)).tolist()
        sink.metric(PERC_LOSS, loss_ep, step_offset + epoch)
        sink.metric(PERC_LOSS_RECON, l_r_ep, step_offset + epoch)
        sink.metric(PERC_LOSS_COND, l_c_ep, step_offset + epoch)
        say((epoch + 1) / work, f"epoch {epoch + 1}/{n_epochs} L_r {l_r_ep:.4f} L_c {l_c_ep:.4f}")
    net.eval()
    model, z_train = _finish(net, frames[tr], states[tr], s_mean, s_std)
    fit_s = time.perf_counter() - t0
    if draw_epochs > 0:

        def drawn(epoch: int) -> None:
            say((n_epochs + DRAW_EPOCH_COST * epoch) / work, f"drawing decoder, epoch {epoch}/{draw_epochs}")

        model.drawer = fit_drawing_decoder(net, x_all, tr, z_train, cfg, seed, device, draw_epochs, drawn)
    report: dict[str, Any] = {
        "loss": loss_ep,
        "loss_recon": l_r_ep,
        "loss_cond": l_c_ep,
        "epochs": n_epochs,
        "draw_epochs": draw_epochs,
        "train_frames": int(len(tr)),
        "val_frames": int(len(split.val)),
        "fit_s": (total_s := time.perf_counter() - t0),  # the drawing decoder's time included
        "draw_s": total_s - fit_s,
    }
    if groups is not None:
        report["val_groups"] = sorted(np.unique(np.asarray(groups)[split.val]).tolist())
    if len(split.val):
        xv = x_all[torch.as_tensor(split.val)]
        with torch.no_grad():
            zs, recons = [], []
            for i in range(0, len(xv), 256):
                z, xh = net(xv[i : i + 256].to(device))
                zs.append(z.cpu())
                recons.append(xh.cpu())
            z, xh = torch.cat(zs), torch.cat(recons)
            box = box_weight(cfg)
            w = pixel_weights(xv, net.mean_image.cpu(), cfg.recon_weight, cfg.goal_weight, xh, box)
            _, vr, vc = vp_losses(
                xv, xh, z, s_all[torch.as_tensor(split.val)], m, cfg.omega, cfg.recon_loss, w
            )
        report["val_loss_recon"], report["val_loss_cond"] = float(vr), float(vc)
        err = evaluate_perception(model, frames[split.val], states[split.val])
        report["err_m"] = err
        for name, e in err.items():
            sink.metric(PERC_ERR_PREFIX + name, e, step_offset + n_epochs)
        show = split.val[np.linspace(0, len(split.val) - 1, min(8, len(split.val))).astype(int)]
    else:
        show = tr[:8]
    if out_dir is not None:
        out = Path(out_dir)
        path = model.save(out / ARTIFACT_MODEL)
        sink.artifact(ARTIFACT_MODEL, path)
        recon = model.decode(model.encode(frames[show]))
        grid = reconstruction_grid(frames[show], recon, out / ARTIFACT_RECONSTRUCTIONS)
        sink.artifact(ARTIFACT_RECONSTRUCTIONS, grid)
    log.info("perception fit in %.1fs: %s", report["fit_s"], report)
    return model, report


def _finish(
    net: AutoEncoder, frames: np.ndarray, states: np.ndarray, s_mean: np.ndarray, s_std: np.ndarray
) -> tuple[PerceptionModel, np.ndarray]:
    """The model with its latent statistics over ``frames``, and those frames' latents in the
    network's units (the drawing decoder learns from them)."""
    m = net.cfg.m
    model = PerceptionModel(net, s_mean, s_std, np.zeros((m, 2)), np.zeros(net.cfg.n), np.ones(net.cfg.n))
    z = model._latents(frames)
    lat = model._to_metres(z)
    model.latent_mean, model.latent_std = lat.mean(axis=0), lat.std(axis=0)
    model.semantic_range = np.stack([states[:, :m].min(axis=0), states[:, :m].max(axis=0)], axis=1)
    return model, z
