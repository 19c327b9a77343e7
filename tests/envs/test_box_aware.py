"""Issue 33: the per-reset floor of episode length and the box-aware reference controller."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from april.envs import make
from april.envs.policies import (
    BoxAwareOracle,
    _segment_hits_box,
    box_waypoints,
    lower_bound_steps,
    oracle_action,
)
from april.envs.reach import ACTION_SCALE


def _brute_floor(d: np.ndarray, radius: float) -> int:
    """The plain reference: the fewest k whose grid of reachable points (every step a corner or face of the
    action cube, 5 values an axis) comes within ``radius``; exact for the L∞ ball, whose points these span."""
    for k in range(1, 20):
        axis = np.linspace(-k * ACTION_SCALE, k * ACTION_SCALE, 4 * k + 1)
        pts = np.array(list(itertools.product(axis, axis, axis)))
        if (np.linalg.norm(pts - d, axis=1) < radius).any():
            return k
    raise AssertionError("unreachable")


@pytest.mark.parametrize(
    "d",
    [
        (0.0, 0.0, 0.0),
        (0.06, 0.0, 0.0),
        (0.1, 0.1, 0.1),
        (0.149, -0.02, 0.13),
        (-0.31, 0.01, 0.0),
        (0.02, 0.27, -0.2),
    ],
)
def test_lower_bound_steps_is_the_first_step_count_whose_action_cube_reaches_the_success_ball(d) -> None:
    d = np.array(d)
    assert lower_bound_steps(np.zeros(3), d, 0.05) == _brute_floor(d, 0.05)


def test_box_waypoints_go_straight_when_clear_and_around_when_blocked() -> None:
    half = np.full(3, 0.035)
    start, goal = np.array([0.0, 0.0, 0.0]), np.array([0.2, 0.0, 0.0])
    assert len(box_waypoints(start, goal, np.array([0.1, 0.2, 0.0]), half)) == 1  # box aside: straight
    centre = np.array([0.1, 0.0, 0.0])  # on the line
    path = box_waypoints(start, goal, centre, half)
    assert len(path) >= 2 and np.allclose(path[-1], goal)
    legs = list(zip([start, *path[:-1]], path, strict=True))
    assert not any(_segment_hits_box(a, b, centre, half) for a, b in legs)
    assert all(w[2] >= centre[2] - 1e-9 for w in path[:-1])  # never under the box: the arm comes from above


def test_the_box_aware_controller_reaches_goals_the_straight_line_leaves_behind_a_box() -> None:
    """Where the straight line stops at the box on the gripper's own path, the controller plans around it and
    arrives. The straight line's other failures (3 of 4 on resets 700-899) are a box above the gripper's
    line pressing on the arm's links, which the grip-site planner does not model: it goes straight there and
    fails as the straight line does (docs/design.md, issue 33)."""
    env = make("reach_obstacle", render=False)
    detoured = reached = other = 0
    try:
        for seed in range(700, 900):
            obs, info = env.reset(seed=seed)
            term = trunc = False
            while not (term or trunc):
                obs, _, term, trunc, _ = env.step(oracle_action(obs["state"]))
            if term:
                continue
            obs, info = env.reset(seed=seed)
            box = info["obstacle"]
            s = obs["state"]
            policy = BoxAwareOracle(s[:3], s[3:], np.array(box["pos"]), np.array(box["half_size"]))
            if len(policy.waypoints) == 1:
                other += 1  # the planner sees the gripper's line clear of the box
                continue
            detoured += 1  # the straight line runs into the box: now plan around it
            term = trunc = False
            while not (term or trunc):
                obs, _, term, trunc, _ = env.step(policy(obs["state"]))
            reached += bool(term)
    finally:
        env.close()
    assert detoured >= 1, (detoured, other)
    assert reached == detoured
