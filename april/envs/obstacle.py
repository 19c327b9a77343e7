"""`reach_obstacle`: `reach` plus a solid box placed at random each episode (paper §4.2, Fig. 4).

The box is added to the MuJoCo model itself (``MjSpec``), as a static body the arm collides with;
each reset moves it by assigning the body's position (no second mocap body, no new model).

## Box placement (per episode, after the goal, from the env's seeded generator)
- with probability ``between_prob`` (default 0.7): centred at a fraction u ~ U(``between_range``)
  (default 0.35-0.65) of the way from the gripper to the goal, plus U(±``jitter``) per axis;
- otherwise uniform in the goal box (initial gripper ± 0.15 m).
A placement is redrawn (up to 100 times) while the box would touch the goal sphere or the gripper's
start (clearance 3 cm); after that the box is parked out of reach and ``info["obstacle"]["parked"]``
says so. Its pose is in ``info["obstacle"]``, never in s̄.
"""

from __future__ import annotations

from typing import Any, ClassVar

import mujoco
import numpy as np

from april.config import EnvName
from april.envs.reach import TARGET_RANGE, ReachEnv

CLEARANCE = 0.03
PARKED = np.array([1.3, 0.2, 0.45])  # on the table, far from the workspace


class ReachObstacleEnv(ReachEnv):
    """`reach` with a randomly placed box between gripper and goal. See module doc."""

    env_name: ClassVar[EnvName] = EnvName.reach_obstacle

    def edit_spec(self, spec: mujoco.MjSpec) -> None:
        super().edit_spec(spec)
        ob = self.cfg.obstacle
        body = spec.worldbody.add_body(name="obstacle0", pos=PARKED.tolist())
        body.add_geom(
            name="obstacle0",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=list(ob.half_size),
            rgba=list(ob.rgba),
            contype=1,
            conaffinity=1,
        )

    def _after_reset(self, rng: np.random.Generator) -> None:
        self._obstacle_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "obstacle0")
        self._parked = True
        pos = PARKED
        for _ in range(100):
            cand = self._draw(rng)
            if self._clear(cand):
                pos, self._parked = cand, False
                break
        self.model.body_pos[self._obstacle_body] = pos

    def _draw(self, rng: np.random.Generator) -> np.ndarray:
        ob = self.cfg.obstacle
        start, goal = self.initial_gripper_pos, self.goal
        if rng.uniform() < ob.between_prob:
            u = rng.uniform(*ob.between_range)
            return start + u * (goal - start) + rng.uniform(-ob.jitter, ob.jitter, size=3)
        return start + rng.uniform(-TARGET_RANGE, TARGET_RANGE, size=3)

    def _clear(self, centre: np.ndarray) -> bool:
        half = np.asarray(self.cfg.obstacle.half_size)
        margin = half + CLEARANCE
        for p in (self.goal, self.initial_gripper_pos):
            if np.all(np.abs(p - centre) < margin):
                return False
        return True

    @property
    def obstacle_pos(self) -> np.ndarray:
        return self.model.body_pos[self._obstacle_body].copy()

    def _info(self) -> dict[str, Any]:
        info = super()._info()
        if hasattr(self, "_obstacle_body"):
            info["obstacle"] = {
                "pos": self.obstacle_pos.tolist(),
                "half_size": list(self.cfg.obstacle.half_size),
                "parked": self._parked,
            }
        return info
