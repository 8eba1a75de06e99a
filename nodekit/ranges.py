"""Range checks the nodes share on their settings, without a command line: each returns the
value as it is kept, or raises a ``ValueError`` saying what is wrong (the caller names the
setting)."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["optional_setting", "volt_range"]

_T = TypeVar("_T")


def optional_setting(name: str, check: Callable[[Any], _T], value: Any) -> _T | None:
    """None if ``value`` is None, else ``check(value)`` with its ``ValueError`` led by the
    setting's ``name`` (``"supply_v must include 0 V ..."``)."""
    if value is None:
        return None
    try:
        return check(value)
    except ValueError as err:
        raise ValueError(f"{name} {err}") from None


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
