"""Reference controllers: the scripted straight-line reference (`oracle_action`: not a floor; a learned
policy that saturates all three action components moves diagonally and beats it) and the random policy."""

from __future__ import annotations

import numpy as np

from april.envs.reach import ACTION_SCALE


def oracle_action(state: np.ndarray) -> np.ndarray:
    """Straight to the goal at full speed.

    The direction is gripper→goal; the largest component is saturated at ±1 (full speed in the
    action box) until the goal is within one step, where the action lands on it exactly.
    Batched over leading dims of ``state`` (..., 6).
    """
    s = np.asarray(state, dtype=np.float64)
    d = s[..., 3:6] - s[..., 0:3]
    peak = np.max(np.abs(d), axis=-1, keepdims=True)
    return d / np.maximum(peak, ACTION_SCALE)


def random_action(rng: np.random.Generator, batch: int | None = None) -> np.ndarray:
    """Uniform in [-1, 1]³ (the exploration policy of paper §4.1)."""
    return rng.uniform(-1.0, 1.0, size=(3,) if batch is None else (batch, 3))


def lower_bound_steps(start: np.ndarray, goal: np.ndarray, radius: float) -> int:
    """The fewest steps any policy needs from ``start`` to within ``radius`` of ``goal`` under the action
    bound (at most ``ACTION_SCALE`` per axis a step: after k steps the gripper lies in the cube of half-width
    k · ACTION_SCALE around the start), with no obstacle: the smallest k ≥ 1 whose cube comes nearer the
    goal than ``radius``. A floor, not a controller (the arm's lag is ignored)."""
    d = np.abs(np.asarray(goal, dtype=np.float64) - np.asarray(start, dtype=np.float64))
    k = 1
    while np.linalg.norm(np.maximum(d - k * ACTION_SCALE, 0.0)) >= radius:
        k += 1
    return k


BOX_MARGIN = 0.045  # m added to the box's half extents: the fingers reach this far from the grip site
WAYPOINT_REACHED = 0.02  # m: close enough to a waypoint to head for the next


def _segment_hits_box(a: np.ndarray, b: np.ndarray, centre: np.ndarray, half: np.ndarray) -> bool:
    """Whether the segment a→b passes through the axis-aligned box (slab test)."""
    lo, hi = centre - half, centre + half
    d = b - a
    t0, t1 = 0.0, 1.0
    for i in range(3):
        if abs(d[i]) < 1e-12:
            if a[i] < lo[i] or a[i] > hi[i]:
                return False
            continue
        u, v = (lo[i] - a[i]) / d[i], (hi[i] - a[i]) / d[i]
        t0, t1 = max(t0, min(u, v)), min(t1, max(u, v))
        if t0 > t1:
            return False
    return True


def box_waypoints(
    start: np.ndarray, goal: np.ndarray, centre: np.ndarray, half: np.ndarray
) -> list[np.ndarray]:
    """The path a box-aware controller follows: ``[goal]`` when the straight line clears the box inflated by
    ``BOX_MARGIN`` (less where start or goal are nearer), else the detour that clears it in the fewest steps
    at full speed (sum of the legs' L∞ lengths) among: one waypoint beside a side face, edge or top corner of
    the inflated box (never below it: the arm comes from above), and over the top (up above the box, across,
    down onto the goal). ``[goal]`` when none clears it."""
    start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
    c, h = np.asarray(centre, dtype=np.float64), np.asarray(half, dtype=np.float64)
    # Inflate by BOX_MARGIN, or less where start or goal lie nearer the box (on its L∞ side): they stay out.
    gap = min(float(np.max(np.abs(p - c) - h)) for p in (start, goal))
    h = h + max(0.0, min(BOX_MARGIN, 0.9 * gap))
    if not _segment_hits_box(start, goal, c, h):
        return [goal]
    top = c[2] + h[2] + 0.01
    paths = [[start * [1, 1, 0] + [0, 0, top], goal * [1, 1, 0] + [0, 0, top], goal]]
    for sx in (-1, 0, 1):
        for sy in (-1, 0, 1):
            for sz in (0, 1):
                if sx or sy or sz:
                    paths.append([c + (h + 0.01) * np.array([sx, sy, sz]), goal])
    best, best_len = [goal], np.inf
    for path in paths:
        legs = list(zip([start, *path[:-1]], path, strict=True))
        if any(_segment_hits_box(a, b, c, h) for a, b in legs):
            continue
        length = sum(float(np.abs(b - a).max()) for a, b in legs)
        if length < best_len:
            best, best_len = [np.asarray(w, dtype=np.float64) for w in path], length
    return best


class BoxAwareOracle:
    """The straight-line oracle made to go around a known box (``april bench envs``: ``box_aware_oracle_len``,
    the limit a policy that perceives the box perfectly could approach): at reset it plans
    :func:`box_waypoints` from the start, then heads for each waypoint in turn at full speed."""

    def __init__(self, start: np.ndarray, goal: np.ndarray, centre: np.ndarray, half: np.ndarray) -> None:
        self.waypoints = box_waypoints(start, goal, centre, half)

    def __call__(self, state: np.ndarray) -> np.ndarray:
        s = np.asarray(state, dtype=np.float64)
        while len(self.waypoints) > 1 and np.linalg.norm(self.waypoints[0] - s[0:3]) < WAYPOINT_REACHED:
            self.waypoints.pop(0)
        return oracle_action(np.concatenate([s[0:3], self.waypoints[0]]))
