"""How the viewer writes numbers (issue 22): rounded, never `-0`; sliders on short steps."""

from __future__ import annotations

import math

from server.viewer.fmt import cm, num, signed
from server.viewer.sliders import nice_step, snap


def test_numbers_are_rounded_and_never_negative_zero() -> None:
    assert num(-0.0, 0) == "0" and num(-0.0001, 2) == "0.00" and num(-0.4, 0) == "0"
    assert num(-1.0, 0) == "-1" and num(0.4150602088314095) == "0.415"
    assert signed(0.5) == "+0.50" and signed(-0.25) == "-0.25" and signed(-0.001) == "0.00"
    assert cm(0.0234) == "2.3 cm" and cm(-0.0004) == "0.0 cm"
    assert num(math.nan) == "nan"


def test_slider_steps_are_powers_of_ten_and_values_sit_on_them() -> None:
    assert nice_step(0.3) == 0.001 and nice_step(4.0) == 0.01 and nice_step(0.05) == 0.0001
    assert snap(0.4150602088314095, 0.001) == 0.415 and str(snap(0.4150602088314095, 0.001)) == "0.415"
    assert snap(-0.0002, 0.001) == 0.0 and str(snap(-0.0002, 0.001)) == "0.0"  # not -0.0
    assert str(snap(1.23456, 0.01)) == "1.23"
