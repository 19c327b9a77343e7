"""The default camera shows the goal: ≥ 4 pixels when unoccluded, on 100 seeded resets at 64×64."""

import numpy as np

from april.envs import make
from april.envs.visibility import goal_pixels


def test_default_camera_shows_the_goal(record_property):
    env = make("reach")
    visible, unoccluded = [], []
    for seed in range(100):
        env.reset(seed=seed)
        v, u = goal_pixels(env)
        visible.append(v)
        unoccluded.append(u)
    env.close()
    visible, unoccluded = np.array(visible), np.array(unoccluded)
    occluded = float(np.mean(visible < 0.5 * unoccluded))
    record_property("occluded_fraction", occluded)
    print(
        f"goal pixels unoccluded min {unoccluded.min()} mean {unoccluded.mean():.1f}; occluded {occluded:.0%}"
    )
    assert unoccluded.min() >= 4
    assert occluded < 0.3


def test_stock_camera_would_not_do():
    """The reason for our camera: from the stock distance (2.5 m) the goal is about a pixel."""
    env = make(
        "reach", camera={"distance": 2.5, "azimuth": 132.0, "elevation": -14.0, "lookat": (1.3, 0.75, 0.55)}
    )
    env.reset(seed=0)
    _, u = goal_pixels(env)
    env.close()
    assert u <= 3
