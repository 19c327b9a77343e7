"""`reach`: the Fetch arm moves its gripper to a red goal sphere (gymnasium-robotics FetchReach-v4).

Departures from the stock env, each needed by the paper's protocol (§4):

## Action Space
| index | action | range | unit |
|---|---|---|---|
| 0 | Δx of the gripper | [-1, 1] | × 0.05 m |
| 1 | Δy of the gripper | [-1, 1] | × 0.05 m |
| 2 | Δz of the gripper | [-1, 1] | × 0.05 m |

The gripper fingers stay closed (the stock env's 4th action is fixed to 0). Actions outside
[-1, 1] are **clipped** (as the stock env does); a wrong shape or a non-finite value is refused with
a ``ValueError``.

## Observation Space
``{"state": s̄, "image": o_t}``: s̄ = (x, y, z, gx, gy, gz), the gripper and goal positions in
metres (world frame), and o_t an RGB image (``image_size``², uint8) from the fixed free camera in
``EnvConfig.camera`` — with ``camera.extra_azimuths``, the RGB images of every view stacked on the
channel axis, (``image_size``, ``image_size``, 3 · views). The stock camera (distance 2.5) shows
the goal as 0-1 pixels at 64×64; ours sits at distance 1.0 looking at the workspace, where an
unoccluded goal covers 4 pixels or more (``tests/envs/test_camera.py`` measures it on 100 seeded
resets). The mocap body's helper geoms (green lines) are made invisible; nothing physical changes.

## Rewards
Sparse, the env's own ``compute_reward``: -1 while the goal distance is ≥ 0.05 m, else 0.

## Episode End
Terminates at success (distance < ``distance_threshold``), which the stock env never does; is
truncated after ``max_steps`` (T = 50) actions.

``info`` carries ``is_success``, ``distance``, ``qpos`` (all joint positions, to replay the
episode in 3-D) and, for the obstacle variant, ``obstacle`` (its pose; not part of s̄).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

try:  # gymnasium-robotics prints a notice about Adroit envs at import; it concerns none of ours
    import farama_notifications

    farama_notifications.notifications.pop("gymnasium_robotics", None)
except ImportError:  # pragma: no cover - the notice package is optional
    pass
from gymnasium_robotics.envs.fetch.reach import MujocoFetchReachEnv  # noqa: E402

from april.config import EnvConfig, EnvName
from april.envs.render import Renderer

ACTION_SCALE = 0.05  # metres per unit action, the stock env's `pos_ctrl *= 0.05`
TARGET_RANGE = 0.15  # the stock env's goal box half-width around the initial gripper position


class _FetchReachFromSpec(MujocoFetchReachEnv):
    """FetchReach-v4 whose MuJoCo model is compiled from an ``MjSpec`` that a variant may edit."""

    def __init__(self, owner: ReachEnv) -> None:
        self._owner = owner
        super().__init__(reward_type="sparse", render_mode=None)

    def _initialize_simulation(self) -> None:  # mirrors MujocoRobotEnv._initialize_simulation
        spec = mujoco.MjSpec.from_file(self.fullpath)
        self._owner.edit_spec(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self._model_names = self._utils.MujocoModelNames(self.model)
        self._env_setup(initial_qpos=self.initial_qpos)
        self.initial_time = self.data.time
        self.initial_qpos = np.copy(self.data.qpos)
        self.initial_qvel = np.copy(self.data.qvel)


class ReachEnv(gym.Env):
    """Fetch reach with 3-D delta actions, stop-on-success and camera images. See module doc."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}
    env_name: ClassVar[EnvName] = EnvName.reach
    has_obstacle: ClassVar[bool] = False

    def __init__(self, cfg: EnvConfig | None = None, **overrides: Any) -> None:
        base = (cfg or EnvConfig(name=self.env_name)).model_dump()
        self.cfg = EnvConfig.model_validate({**base, **overrides, "name": self.env_name})
        self._fetch = _FetchReachFromSpec(self)
        self._fetch.distance_threshold = self.cfg.distance_threshold
        self.model: mujoco.MjModel = self._fetch.model
        self.data: mujoco.MjData = self._fetch.data
        self._grip_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "robot0:grip")
        self.initial_gripper_pos = self._fetch.initial_gripper_xpos.copy()
        s = self.cfg.image_size
        self.action_space = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
        obs_spaces: dict[str, spaces.Space] = {
            "state": spaces.Box(-np.inf, np.inf, shape=(6,), dtype=np.float64)
        }
        if self.cfg.render:
            obs_spaces["image"] = spaces.Box(0, 255, shape=(s, s, self.cfg.camera.channels), dtype=np.uint8)
        self.observation_space = spaces.Dict(obs_spaces)
        self._renderers: list[Renderer] = []
        self.t = 0
        self.renders = 0  # every rendered frame, counted as simulator time in the reports

    # --- model editing (variants override and call super) -------------------------------------
    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        """Hide the mocap body's helper geoms: they are drawing aids, not part of the scene."""
        mocap = spec.body("robot0:mocap")
        for geom in mocap.geoms:
            geom.rgba = [0.0, 0.0, 0.0, 0.0]

    # --- gymnasium API ------------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        self._fetch.reset(seed=seed)
        self._after_reset(self._fetch.np_random)
        mujoco.mj_forward(self.model, self.data)
        self.t = 0
        return self._obs(), self._info()

    def _after_reset(self, rng: np.random.Generator) -> None:
        """Hook for variants: place things after the goal was drawn (same seeded generator)."""

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (3,):
            raise ValueError(f"action must have shape (3,) = (Δx, Δy, Δz), got shape {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        a = np.clip(a, -1.0, 1.0)
        _, reward, _, _, _ = self._fetch.step(np.append(a, 0.0))
        self.t += 1
        info = self._info()
        terminated = bool(info["is_success"])
        truncated = not terminated and self.t >= self.cfg.max_steps
        return self._obs(), float(reward), terminated, truncated, info

    def render(self) -> np.ndarray:
        """RGB observation of the current state, (image_size, image_size, 3 · views) uint8.

        Each view is one render (``renders`` counts them all)."""
        cam = self.cfg.camera
        if not self._renderers:
            self._renderers = [
                Renderer(self.model, self.cfg.image_size, cam.view(i), self.cfg.antialias)
                for i in range(cam.views)
            ]
        self._fetch._render_callback()  # moves the target site to the goal
        self.renders += len(self._renderers)
        return np.concatenate([r.render(self.data) for r in self._renderers], axis=-1)

    def render_with_goal(
        self, goal: np.ndarray, obstacle_rng: np.random.Generator | None = None
    ) -> np.ndarray:
        """Render the current arm with the goal sphere drawn at ``goal`` (for perception data).

        With ``obstacle_rng`` an env with an obstacle also re-places it for this one frame
        (:meth:`_rearrange`); everything is put back before the method returns.
        """
        saved = self._fetch.goal.copy()
        self._fetch.goal = np.asarray(goal, dtype=np.float64).copy()
        undo = self._rearrange(obstacle_rng) if obstacle_rng is not None else None
        try:
            return self.render()
        finally:
            if undo is not None:
                undo()
            self._fetch.goal = saved
            self._fetch._render_callback()  # mj_forward: the episode's scene back in the data

    def _rearrange(self, rng: np.random.Generator) -> Callable[[], None] | None:
        """Scene changes beyond the goal for one re-render (the goal is already moved); their undo."""
        return None

    def close(self) -> None:
        for r in self._renderers:
            r.close()
        self._renderers = []

    # --- state access -------------------------------------------------------------------------
    @property
    def goal(self) -> np.ndarray:
        return self._fetch.goal.copy()

    @property
    def gripper_pos(self) -> np.ndarray:
        return self.data.site_xpos[self._grip_site].copy()

    def semantic_state(self) -> np.ndarray:
        """s̄ = (x, y, z, gx, gy, gz)."""
        return np.concatenate([self.gripper_pos, self.goal])

    def qpos(self) -> np.ndarray:
        return self.data.qpos.copy()

    def sample_goal(self, rng: np.random.Generator) -> np.ndarray:
        """A goal drawn as the env draws it (uniform in the box around the initial gripper)."""
        return self.initial_gripper_pos + rng.uniform(-TARGET_RANGE, TARGET_RANGE, size=3)

    def goal_near(self, point: np.ndarray, radius: float, rng: np.random.Generator) -> np.ndarray:
        """A goal uniform in the ball of ``radius`` around ``point``, clipped to the goal box."""
        d = rng.normal(size=3)
        d *= radius * rng.random() ** (1 / 3) / max(float(np.linalg.norm(d)), 1e-9)
        lo, hi = self.initial_gripper_pos - TARGET_RANGE, self.initial_gripper_pos + TARGET_RANGE
        return np.clip(np.asarray(point, dtype=np.float64) + d, lo, hi)

    def compute_reward(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        """The env's own sparse reward, batched over leading dims."""
        return self._fetch.compute_reward(np.asarray(achieved), np.asarray(desired), None)

    def is_success(self, achieved: np.ndarray, desired: np.ndarray) -> np.ndarray:
        d = np.linalg.norm(np.asarray(achieved) - np.asarray(desired), axis=-1)
        return d < self.cfg.distance_threshold

    def _obs(self) -> dict[str, np.ndarray]:
        obs = {"state": self.semantic_state()}
        if self.cfg.render:
            obs["image"] = self.render()
        return obs

    def _info(self) -> dict[str, Any]:
        grip, goal = self.gripper_pos, self.goal
        dist = float(np.linalg.norm(grip - goal))
        return {
            "is_success": dist < self.cfg.distance_threshold,
            "distance": dist,
            "qpos": self.qpos(),
            "t": self.t,
        }
