"""Issue 33: a short seeded (8,6) fit on `reach_obstacle` under the default recipe puts the box in its free
dims, clearly beyond what the exact s̄ tells of it.

The default recipe does since 2026-12-25 (docs/design.md, Perception, "The box in the free dims": the free
dims are keypoints of o − ō and the box's pixels weigh 1 + 100): free dims R² 0.67, exact s̄ -0.16. Under
eq. 9's plain mean (the default until then, when this test was a strict xfail): free dims -0.01.

The probe (:func:`april.perception.probe_r2`, leave-one-out, linear) reads the free dims 6, 7 alone of the
first frames of 40 validation resets and predicts the box centre's x and y; the exact s̄ (gripper and goal)
is the baseline: what a box-blind encoder's dims could hold at most. The fit is tests/support/box_decoder.py's.
"""

from __future__ import annotations

import numpy as np
import pytest

from april.perception import probe_r2
from tests.support.box_decoder import box_decoder

pytestmark = pytest.mark.timeout(1200)

MARGIN = 0.3  # R² above the exact s̄'s, mean over box x and y


def _r2(features: np.ndarray, boxes: np.ndarray) -> float:
    return float(np.mean(probe_r2(features, boxes)[:2]))


def test_the_free_dims_hold_the_box_clearly_beyond_what_s_bar_tells() -> None:
    fit = box_decoder()
    f = fit.frames
    free = fit.model.encode(f.first)[:, 6:]
    r2_free, r2_state = _r2(free, f.boxes), _r2(f.states, f.boxes)
    print(f"free dims R² {r2_free:.2f}, exact s̄ R² {r2_state:.2f} ({len(f.first)} resets)")  # noqa: T201
    assert r2_free >= r2_state + MARGIN, (r2_free, r2_state)
