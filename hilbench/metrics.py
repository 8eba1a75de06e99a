"""Step-response metrics from any time series: the one function the whole bench uses.

Conventions follow MATLAB ``stepinfo`` (which the paper's Table I comes from):

- the step is measured from ``y_initial`` (the value at the step) to ``y_final`` (by default
  the last sample; pass the known final value when there is one, as for the continuous
  reference);
- rise time: from 10 % to 90 % of the way from ``y_initial`` to ``y_final``;
- settling time: from the step until ``|y - y_final|`` stays within 2 % of
  ``|y_final - y_initial|`` (for Table I's cases, whose overshoot is below 100 %, this is
  the same as MATLAB's "2 % of the peak error");
- overshoot: the peak beyond ``y_final``, in % of ``y_final - y_initial`` (0 if none);
- peak: the largest ``|y|`` after the step, and when it occurs.

Crossing times are interpolated linearly between samples, so a 1 ms series gives times
good to well under a millisecond. Times are seconds after the step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np
from numpy.typing import ArrayLike

from nodekit.settings import positive, setting, validate

__all__ = ["PAPER_CRITERIA", "Criteria", "StepMetrics", "last_per_instant", "step_metrics"]


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures; NaN where a figure does not exist (never rose, never settled)."""

    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    steady_state: float
    peak: float
    peak_time_s: float
    initial: float

    def steady_state_error(self, target: float) -> float:
        """``|target - steady_state|`` as a fraction of the step ``|target - initial|``."""
        step = abs(target - self.initial)
        return abs(target - self.steady_state) / step if step else math.nan

    def figures(self) -> dict[str, float | None]:
        """The four figures of the paper's Table I, JSON-ready."""
        d = self.to_dict()
        return {
            k: d[k] for k in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state")
        }

    def to_dict(self) -> dict[str, float | None]:
        """JSON-ready: NaN becomes ``None`` (JSON has no NaN)."""
        return {
            k: (None if isinstance(v, float) and math.isnan(v) else v)
            for k, v in asdict(self).items()
        }


@dataclass(frozen=True)
class Criteria:
    """Design criteria for a step (the paper: settling < 2 s, overshoot < 5 %, error < 1 %).
    A settings section (``nodekit.settings``): ``hilbench tune``'s criteria options are
    views of these fields."""

    settling_time_s: float = setting(
        2.0, "settling time (into a band of 2 percent of the step) below this, s", check=positive
    )
    overshoot_pct: float = setting(5.0, "overshoot below this, percent of the step", check=positive)
    steady_state_error: float = setting(
        0.01, "steady-state error below this, a fraction of the step", check=positive
    )

    def __post_init__(self) -> None:
        validate(self)

    def check(self, m: StepMetrics, target: float) -> dict[str, bool]:
        """Each criterion: met or not (a NaN figure never meets one)."""
        return {
            "settling_time_s": m.settling_time_s < self.settling_time_s,
            "overshoot_pct": m.overshoot_pct < self.overshoot_pct,
            "steady_state_error": m.steady_state_error(target) < self.steady_state_error,
        }

    def met(self, m: StepMetrics, target: float) -> bool:
        return all(self.check(m, target).values())


PAPER_CRITERIA = Criteria()


def last_per_instant(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` keeping the last sample of each run of equal times (``t`` in order).

    Two level frames at one instant (a delayed frame and a fresh one, with faults): the
    receiver ends up with the later one in bus order, so the series keeps that one, and
    ``step_metrics`` gets the increasing times it needs. The bench's run and ``hilbench
    metrics`` on its log both use this, so they measure the same series."""
    if t.size > 1 and not np.all(np.diff(t) > 0):
        last = np.append(np.diff(t) > 0, True)
        return t[last], y[last]
    return t, y


def _crossing(t: np.ndarray, s: np.ndarray, level: float) -> float:
    """First time the normalised response ``s`` reaches ``level`` (interpolated), or NaN."""
    above = np.flatnonzero(s >= level)
    if above.size == 0:
        return math.nan
    k = int(above[0])
    if k == 0:
        return float(t[0])
    s0, s1 = s[k - 1], s[k]
    return float(t[k - 1] + (level - s0) / (s1 - s0) * (t[k] - t[k - 1]))


def step_metrics(
    t: ArrayLike,
    y: ArrayLike,
    *,
    t_step: float | None = None,
    y_initial: float | None = None,
    y_final: float | None = None,
    settling_band: float = 0.02,
    rise_limits: Sequence[float] = (0.1, 0.9),
) -> StepMetrics:
    """Metrics of the response ``y(t)`` to a step applied at ``t_step`` (default ``t[0]``).

    Samples before ``t_step`` are ignored; ``y_initial`` defaults to the first sample at or
    after the step, ``y_final`` to the last sample.
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise ValueError(f"t and y must be 1-D and of one length, got {t.shape} and {y.shape}")
    if t_step is not None:
        keep = t >= t_step
        t, y = t[keep], y[keep]
    if t.size < 2:
        raise ValueError("a step response needs at least two samples after the step")
    if np.any(np.diff(t) <= 0):
        raise ValueError("sample times must increase")
    t = t - (t[0] if t_step is None else t_step)
    y0 = float(y[0]) if y_initial is None else float(y_initial)
    yf = float(y[-1]) if y_final is None else float(y_final)
    dy = yf - y0
    peak_k = int(np.argmax(np.abs(y)))
    peak, peak_time = float(abs(y[peak_k])), float(t[peak_k])
    if dy == 0 or not math.isfinite(dy):
        nan = math.nan
        return StepMetrics(nan, nan, nan, yf, peak, peak_time, y0)
    s = (y - y0) / dy  # 0 at the start, 1 at the final value, whatever the step's sign
    low, high = rise_limits
    rise = _crossing(t, s, high) - _crossing(t, s, low)
    err = np.abs(s - 1.0) - settling_band
    outside = np.flatnonzero(err > 0)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == t.size - 1:
        settling = math.nan  # still outside the band at the last sample
    else:
        k = int(outside[-1])
        settling = float(t[k] + err[k] / (err[k] - err[k + 1]) * (t[k + 1] - t[k]))
    overshoot = max(0.0, float(np.max(s)) - 1.0) * 100.0
    return StepMetrics(rise, settling, overshoot, yf, peak, peak_time, y0)
