"""Offscreen rendering of a MuJoCo model from the configured fixed camera (EGL, headless).

Every render in the package goes through :func:`make_renderer`, which is where one crash is fixed
for the whole package: with PyPI's torch (which brings triton and its own LLVM), building a torch
optimizer *after* Mesa's EGL driver has been loaded kills the process in libLLVM. Loading
``torch._dynamo`` first makes triton's LLVM the one the process resolves, and the clash goes away.
``tests/envs/test_render_then_train.py`` renders, builds Adam and trains a step in one process.
"""

from __future__ import annotations

import atexit
import logging
import weakref

import mujoco
import numpy as np

from april.config import CameraConfig

log = logging.getLogger(__name__)
_llvm_order_fixed = False
_live: weakref.WeakSet[Renderer] = weakref.WeakSet()


def _close_all() -> None:
    """Free GL contexts before EGL is torn down (else noisy EGL_NOT_INITIALIZED at exit)."""
    for r in list(_live):
        r.close()


def _load_torch_llvm_first() -> None:
    """Import torch._dynamo (and with it triton) before Mesa's LLVM is loaded. Idempotent."""
    global _llvm_order_fixed
    if _llvm_order_fixed:
        return
    try:
        import torch._dynamo  # noqa: F401
    except ImportError:  # torch is a dependency, but rendering alone should not need it
        log.debug("torch not importable; skipping the LLVM load-order fix")
    _llvm_order_fixed = True


def make_camera(cfg: CameraConfig) -> mujoco.MjvCamera:
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance = cfg.distance
    cam.azimuth = cfg.azimuth
    cam.elevation = cfg.elevation
    cam.lookat[:] = cfg.lookat
    return cam


class Renderer:
    """An RGB renderer bound to one model and one camera.

    ``antialias`` (``env.antialias``): ``"msaa"`` is MuJoCo's own 4× multisampling; ``"supersample"``
    renders at twice the size without multisampling and averages each 2×2 block (the same four
    samples per pixel; on Mesa's software renderer 2.1× faster, 1.8 grey levels from msaa on
    average); ``"none"`` is one sample per pixel (2.8× faster, aliased edges).
    """

    def __init__(
        self, model: mujoco.MjModel, size: int, camera: CameraConfig, antialias: str = "msaa"
    ) -> None:
        _load_torch_llvm_first()
        if antialias not in ("msaa", "supersample", "none"):
            raise ValueError(f"env.antialias: unknown {antialias!r}; allowed: msaa, supersample, none")
        self.factor = 2 if antialias == "supersample" else 1
        side = size * self.factor
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, side)
        model.vis.global_.offheight = max(model.vis.global_.offheight, side)
        self.size = size
        self.camera_cfg = camera
        self.camera = make_camera(camera)
        self.option = mujoco.MjvOption()
        samples = model.vis.quality.offsamples  # read when the GL context is made: set it for ours only
        model.vis.quality.offsamples = samples if antialias == "msaa" else 0
        try:
            self._r = mujoco.Renderer(model, height=side, width=side)
        finally:
            model.vis.quality.offsamples = samples
        self._closed = False
        if not _live:  # after mujoco.egl registered its own exit hook, so ours runs first
            atexit.register(_close_all)
        _live.add(self)

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """(size, size, 3) uint8."""
        self._r.update_scene(data, camera=self.camera, scene_option=self.option)
        img = self._r.render()
        if self.factor == 1:
            return img.copy()
        f, s = self.factor, self.size
        blocks = img.reshape(s, f, s, f, 3).sum(axis=(1, 3), dtype=np.uint16)
        return ((blocks + f * f // 2) // (f * f)).astype(np.uint8)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._r.close()


def split_views(image: np.ndarray) -> list[np.ndarray]:
    """An observation of k views, (..., H, W, 3k), as its k RGB views (..., H, W, 3)."""
    img = np.asarray(image)
    k = img.shape[-1] // 3
    if img.shape[-1] != 3 * k or k == 0:
        raise ValueError(f"an observation's last axis must hold 3 channels per view, got shape {img.shape}")
    return [img[..., 3 * i : 3 * i + 3] for i in range(k)]


def tile_views(image: np.ndarray) -> np.ndarray:
    """An observation of k views, (..., H, W, 3k), as one RGB picture: the views side by side,
    (..., H, k·W, 3). A one-view image comes back unchanged."""
    img = np.asarray(image)
    views = split_views(img)
    return img if len(views) == 1 else np.concatenate(views, axis=-2)
