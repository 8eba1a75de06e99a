"""Range checks the nodes share on their settings, without a command line: each returns the
value as it is kept, or raises a ``ValueError`` saying what is wrong (the caller names the
setting)."""

from __future__ import annotations

import math
from typing import Any

__all__ = ["volt_range"]


def volt_range(value: Any) -> tuple[float, float]:
    """``(min, max)`` in V as floats from any pair, or a ``ValueError`` saying what is wrong
    (the caller names the setting): two finite numbers with ``min < max``. The ECU's output
    limits and the plant's supply are both such a range."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"must be two numbers (min, max) in V, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"must be finite with min < max, got [{lo:g}, {hi:g}] V")
    return lo, hi
