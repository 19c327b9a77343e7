"""`reach_obstacle`: `reach` plus a solid box placed at random each episode (paper §4.2, Fig. 4).

The box is added to the MuJoCo model itself (``MjSpec``), as a static body the arm collides with;
each reset moves it by assigning the body's position (no second mocap body, no new model).

## Box placement (per episode, after the goal, from the env's seeded generator)
- with probability ``between_prob`` (default 0.7): centred at a fraction u ~ U(``between_range``)
  (default 0.35-0.65) of the way from the gripper to the goal, plus U(±``jitter``) per axis;
- otherwise uniform in the goal box (initial gripper ± 0.15 m).
A placement is redrawn (up to 100 times) while the box would touch the goal sphere or the gripper's
start (clearance 3 cm); after that the box is parked out of reach and ``info["obstacle"]["parked"]``
says so. Its pose is in ``info["obstacle"]``, never in s̄, with ``between``: whether the accepted
draw was a "between" one.

Each redraw tosses the coin again, and a "between" draw is refused far more often (with the default
3.5 cm box it is refused whenever it lies within 6.5 cm of the start or the goal on all three axes,
which the middle of a short gripper→goal segment does), so fewer boxes than ``between_prob`` end up
between gripper and goal: 17% of the test resets at the defaults (`april bench envs`,
``obstacle_between``).

## Re-placed for perception data
``render_with_goal(goal, obstacle_rng)`` (:meth:`_rearrange`; the exploration's goal re-renders, with
``explore.obstacle_resample``) also draws a new box for that one frame, the same way, relative to
the current gripper and the new goal, then puts the episode's box back. Without it the perception
data would hold one box placement per exploration episode (15), and an encoder trained on them
misplaces the goal beside a box in a new place (measured: docs/design.md, Perception).
"""

from __future__ import annotations

from collections.abc import Callable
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
    has_obstacle: ClassVar[bool] = True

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
        pos, self._between = self._place(rng, self.initial_gripper_pos, self.goal)
        self._parked = pos is None
        self.model.body_pos[self._obstacle_body] = PARKED if pos is None else pos

    def _place(
        self, rng: np.random.Generator, start: np.ndarray, goal: np.ndarray
    ) -> tuple[np.ndarray | None, bool]:
        """A box centre clear of ``start`` and ``goal`` (module doc) and whether it was a "between"
        draw, or (None, False) after 100 draws."""
        ob = self.cfg.obstacle
        margin = np.asarray(ob.half_size) + CLEARANCE
        for _ in range(100):
            between = rng.uniform() < ob.between_prob
            if between:
                u = rng.uniform(*ob.between_range)
                cand = start + u * (goal - start) + rng.uniform(-ob.jitter, ob.jitter, size=3)
            else:
                cand = self.initial_gripper_pos + rng.uniform(-TARGET_RANGE, TARGET_RANGE, size=3)
            if not any(np.all(np.abs(p - cand) < margin) for p in (start, goal)):
                return cand, between
        return None, False

    def _rearrange(self, rng: np.random.Generator) -> Callable[[], None] | None:
        """The box re-placed for one goal re-render (module doc); the undo puts the episode's back."""
        if not hasattr(self, "_obstacle_body"):  # not reset yet: no box placed
            return None
        body = self._obstacle_body
        saved = self.model.body_pos[body].copy()
        pos, _ = self._place(rng, self.gripper_pos, self.goal)
        if pos is not None:
            self.model.body_pos[body] = pos

        def undo() -> None:
            self.model.body_pos[body] = saved

        return undo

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
                "between": self._between,
            }
        return info
