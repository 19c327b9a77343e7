"""The default camera shows the goal: ≥ 4 pixels when unoccluded, on 100 seeded resets at 64×64."""

from april.envs import make
from april.envs.visibility import camera_report, goal_pixels


def test_default_camera_shows_the_goal(record_property):
    env = make("reach")
    report = camera_report(env, resets=100)
    env.close()
    record_property("occluded_fraction", report["occluded_fraction"])
    print(f"goal pixels on 100 resets: {report}")
    assert report["goal_px_unoccluded_min"] >= 4
    assert report["occluded_fraction"] < 0.3


def test_stock_camera_would_not_do():
    """The reason for our camera: from the stock distance (2.5 m) the goal is about a pixel."""
    env = make(
        "reach", camera={"distance": 2.5, "azimuth": 132.0, "elevation": -14.0, "lookat": (1.3, 0.75, 0.55)}
    )
    env.reset(seed=0)
    _, u = goal_pixels(env)
    env.close()
    assert u <= 3
