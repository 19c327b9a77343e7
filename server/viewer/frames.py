"""Observation frames of a stored episode, re-rendered from its recorded state when not stored.

An episode is stored with its frames only where the run kept them; otherwise the viewer renders
each step itself with the env's own renderer and camera (same ``EnvConfig``), from the recorded
joint positions, goal and obstacle pose, so the image is the one the agent saw. MuJoCo's EGL
context belongs to the thread that made it, so every render runs on one worker thread.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor

import mujoco
import numpy as np

from april.config import EnvConfig
from april.envs import ReachEnv, make
from april.metrics import EpisodeRecord

log = logging.getLogger(__name__)


class EpisodeRenderer:
    """Renders (T+1, H, W, 3) uint8 frames of an episode for one env config, on its own thread."""

    def __init__(self, cfg: EnvConfig) -> None:
        self.cfg = cfg.model_copy(update={"render": True})
        self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viewer-render")
        self._env: ReachEnv | None = None

    def _render(self, record: EpisodeRecord) -> np.ndarray:
        if self._env is None:
            self._env = make(self.cfg)
            self._env.reset(seed=0)
        env = self._env
        body = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_BODY, "obstacle0")
        if body >= 0 and record.obstacle:
            env.model.body_pos[body] = record.obstacle["pos"]
        goal = np.asarray(record.goal, dtype=np.float64)
        out = []
        for q in np.asarray(record.qpos, dtype=np.float64):
            env.data.qpos[:] = q
            mujoco.mj_forward(env.model, env.data)
            out.append(env.render_with_goal(goal))
        return np.stack(out)

    def render(self, record: EpisodeRecord) -> np.ndarray:
        """The frames of ``record`` (blocks until rendered)."""
        return self._pool.submit(self._render, record).result()

    def close(self) -> None:
        def _close() -> None:
            if self._env is not None:
                self._env.close()
                self._env = None

        self._pool.submit(_close).result()
        self._pool.shutdown(wait=True)
