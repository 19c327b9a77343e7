"""Latent sliders: one slider per latent dim of a run's decoder φ_dec (paper §3.2, eq. 9-11).

The first m sliders are the semantic dims, named after s̄ = (x, y, z, gx, gy, gz) and ranging over
the decoder's training range in metres (``PerceptionModel.semantic_range``); the other n − m are
auxiliary dims ranging over ±3 std of their training distribution (``latent_mean``/``latent_std``),
each labelled with what the run's own probes found it holds (``probes.json``, :mod:`april.probes`:
"z7 · box y, R² 0.86", "z6 · nothing linear"; "aux z6" for a run fitted without them).
Moving a slider decodes the latent at once and shows the image (upscaled), and moves the
perceived gripper/goal marker in the scene for a semantic dim. "Encode this frame" sets the sliders
to φ_enc of the current playback frame; "reset" returns to that encoding.

Sliders dragged faster than the decoder runs are coalesced: a decode always uses the latest
values, and at most one decode per client runs at a time, so latency stays one decode long.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import viser

from april.metrics import SEMANTIC_NAMES
from server.viewer.playback import encode_png, show_gui_image, upscale
from server.viewer.scene import MujocoScene

log = logging.getLogger(__name__)

SLIDER_STEPS = 200  # about this many steps over each slider's range (the step is rounded: nice_step)
SEMANTIC_STEP = 0.001  # metres: a semantic slider moves by 1 mm
AUX_STD = 3.0
# a free dim's slider moves by at least this (latent units), so it shows 3 decimals at most: a free
# keypoint that barely moves across frames (issue 33: spread 0.001 where it follows nothing) would
# otherwise get a 1e-5 step and five-decimal values
AUX_MIN_STEP = 0.001


def nice_step(span: float, steps: int = SLIDER_STEPS) -> float:
    """A power of ten near ``span / steps`` (0.01, 0.001, …), so the values a slider shows are short."""
    raw = max(float(span) / steps, 1e-6)
    return float(10.0 ** math.floor(math.log10(raw)))


def snap(value: float, step: float) -> float:
    """``value`` on the slider's grid of ``step``, written with the step's decimals (no 0.41506020…)."""
    decimals = max(0, -math.floor(math.log10(step)))
    return round(round(float(value) / step) * step, decimals) + 0.0


class Decoder(Protocol):
    """The part of ``april.perception.PerceptionModel`` the sliders use."""

    n: int
    m: int
    semantic_range: np.ndarray  # (m, 2) metres
    latent_mean: np.ndarray  # (n,)
    latent_std: np.ndarray  # (n,)

    def encode(self, images: np.ndarray) -> np.ndarray: ...

    def decode(self, latents: np.ndarray) -> np.ndarray: ...


def slider_ranges(decoder: Decoder, labels: dict[int, str] | None = None) -> list[tuple[str, float, float]]:
    """(label, min, max) of each latent dim (module doc), unrounded (see :func:`slider_grid`);
    ``labels``: the free dims' labels from the run's probes ({dim: label})."""
    out = []
    for i in range(decoder.n):
        if i < decoder.m:
            lo, hi = (float(v) for v in decoder.semantic_range[i])
            name = f"{SEMANTIC_NAMES[i]} (m)" if i < len(SEMANTIC_NAMES) else f"s{i}"
        else:
            mu, sd = float(decoder.latent_mean[i]), float(decoder.latent_std[i])
            sd = sd if sd > 1e-6 else 1.0
            lo, hi = mu - AUX_STD * sd, mu + AUX_STD * sd
            name = (labels or {}).get(i, f"aux z{i}")
        if hi <= lo:
            hi = lo + 1e-3
        out.append((name, lo, hi))
    return out


def slider_grid(
    decoder: Decoder, labels: dict[int, str] | None = None
) -> list[tuple[str, float, float, float]]:
    """(label, min, max, step) of each slider: 1 mm steps on the semantic dims, a power of ten on the
    others, the ends moved outwards onto the grid."""
    out = []
    for i, (name, lo, hi) in enumerate(slider_ranges(decoder, labels)):
        step = SEMANTIC_STEP if i < decoder.m else max(nice_step(hi - lo), AUX_MIN_STEP)
        lo_s, hi_s = snap(math.floor(lo / step) * step, step), snap(math.ceil(hi / step) * step, step)
        out.append((name, lo_s, hi_s if hi_s > lo_s else snap(lo_s + step, step), step))
    return out


class LatentSliders:
    """The sliders panel of one client (module doc). Without a decoder it explains why it is empty."""

    def __init__(
        self,
        gui: viser.GuiApi,
        scene: MujocoScene,
        decoder: Decoder | None,
        *,
        blank: np.ndarray,
        current_frame: Callable[[], np.ndarray | None] = lambda: None,
        reason: str = "",
        flush: Callable[[], None] = lambda: None,
        labels: dict[int, str] | None = None,
    ) -> None:
        self.gui, self.scene, self.decoder = gui, scene, decoder
        self.flush = flush  # send now instead of at the end of viser's 1/60 s message window
        self.current_frame = current_frame
        self.sliders: list[Any] = []
        self.latencies_ms: list[float] = []
        self.decodes = 0
        self._lock = threading.Lock()
        self._busy = False
        self._dirty = False
        self._suspend = False
        self._anchor: np.ndarray | None = None
        self._arrived = 0.0
        if decoder is None:
            self.note = gui.add_markdown(
                reason
                or "This run has no decoder: its policy reads the ground-truth state s̄, so no "
                "perception network was trained and there is nothing to decode."
            )
            self.image = None
            return
        self.note = gui.add_markdown(
            f"φ_dec with n = {decoder.n} latent dims, the first m = {decoder.m} in metres."
        )
        self.image = gui.add_image(upscale(blank), label="decoded φ_dec(z)", format="png")
        self.encode_button = gui.add_button("Encode this frame")
        self.reset_button = gui.add_button("Reset")
        grid = slider_grid(decoder, labels)
        start = np.array([snap((lo + hi) / 2, step) for _, lo, hi, step in grid])
        for i, (name, lo, hi, step) in enumerate(grid):
            s = gui.add_slider(name, min=lo, max=hi, step=step, initial_value=float(start[i]))
            s.on_update(self._on_slider)
            self.sliders.append(s)
        self.encode_button.on_click(lambda _: self.encode_current())
        self.reset_button.on_click(lambda _: self.reset())
        self._anchor = start
        self.refresh()

    # --- values -------------------------------------------------------------------------------
    def latent(self) -> np.ndarray:
        """The latent the sliders show, (n,)."""
        return np.array([float(s.value) for s in self.sliders], dtype=np.float64)

    def set_latent(self, z: np.ndarray) -> None:
        """Set every slider (clipped to its range) and decode once."""
        if self.decoder is None:
            return
        self._suspend = True
        try:
            for s, v in zip(self.sliders, np.asarray(z, dtype=np.float64), strict=True):
                s.value = snap(float(np.clip(v, s.min, s.max)), float(s.step))
        finally:
            self._suspend = False
        self.refresh()

    def encode_current(self) -> np.ndarray | None:
        """Set the sliders to φ_enc of the current playback frame; it becomes the reset point."""
        frame = self.current_frame()
        if self.decoder is None or frame is None:
            return None
        z = np.asarray(self.decoder.encode(frame[None]))[0]
        self._anchor = z
        self.set_latent(z)
        return z

    def reset(self) -> None:
        """Back to the last encoded frame (or the ranges' centres before any encoding)."""
        if self._anchor is not None:
            self.set_latent(self._anchor)

    # --- decoding -----------------------------------------------------------------------------
    def _on_slider(self, _event: Any) -> None:
        if not self._suspend:
            self.refresh()

    def refresh(self) -> None:
        """Decode the current slider values and show the image (coalescing; see module doc)."""
        if self.decoder is None:
            return
        with self._lock:
            self._dirty = True
            self._arrived = self._arrived or time.perf_counter()
            if self._busy:
                return
            self._busy = True
        while True:
            with self._lock:
                if not self._dirty:
                    self._busy = False
                    return
                self._dirty = False
                arrived, self._arrived = self._arrived, 0.0
            self._decode_and_show(self.latent())
            self.latencies_ms.append((time.perf_counter() - arrived) * 1000.0)

    def _decode_and_show(self, z: np.ndarray) -> None:
        assert self.decoder is not None and self.image is not None
        img = np.asarray(self.decoder.decode(z[None]))[0]
        show_gui_image(self.image, encode_png(upscale(img)))  # zlib level 1: 4× faster than viser's default
        self.decodes += 1
        if self.decoder.m >= 3:
            self.scene.set_perceived(z[: min(self.decoder.m, 6)])
        self.flush()

    def decoded(self) -> np.ndarray:
        """The image last shown (H·4, W·4, 3)."""
        if self.image is None:
            raise RuntimeError("sliders: this run has no decoder, so there is no decoded image")
        return self.image.image
