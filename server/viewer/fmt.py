"""How the viewer writes numbers: rounded to what the reader can use, and never ``-0``."""

from __future__ import annotations

import math


def num(value: float, digits: int = 3) -> str:
    """``value`` with ``digits`` decimals; a value that rounds to zero is ``0``, not ``-0``
    (``num(-0.0001, 2) == "0.00"``, ``num(-0.0, 0) == "0"``); NaN and infinities by name."""
    v = float(value)
    if not math.isfinite(v):
        return str(v)
    r = round(v, digits) + 0.0  # -0.0 + 0.0 is +0.0
    return f"{r:.{digits}f}"


def signed(value: float, digits: int = 2) -> str:
    """Like :func:`num` with an explicit sign on non-zero values (``+0.50``, ``-0.25``, ``0.00``)."""
    s = num(value, digits)
    return s if s.startswith("-") or float(s) == 0 else f"+{s}"


def cm(metres: float, digits: int = 1) -> str:
    """A distance in metres written in centimetres: ``cm(0.0234) == "2.3 cm"``."""
    return f"{num(100.0 * float(metres), digits)} cm"
