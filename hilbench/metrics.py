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
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING, Any

from nodekit.settings import positive, setting, validate

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import ArrayLike

# numpy is imported by the functions that compute: the criteria (``PAPER_CRITERIA``) are
# command-line defaults, and a command's ``--help`` imports no numpy.

__all__ = [
    "FIGURES",
    "PAPER_CRITERIA",
    "RETURN_TOLERANCE",
    "Criteria",
    "StepMetrics",
    "last_per_instant",
    "step_metrics",
    "step_metrics_of_blocks",
]


@dataclass(frozen=True)
class StepMetrics:
    """Step-response figures; NaN where a figure does not exist, and then ``undefined``
    says why (figure name -> reason): a response that never reached 90 % of its step has
    no rise time, one that ends where it started has no step to measure at all."""

    rise_time_s: float
    settling_time_s: float
    overshoot_pct: float
    steady_state: float
    peak: float
    peak_time_s: float
    initial: float
    undefined: dict[str, str] = field(default_factory=dict)

    def steady_state_error(self, target: float) -> float:
        """``|target - steady_state|`` as a fraction of the step ``|target - initial|``."""
        step = abs(target - self.initial)
        return abs(target - self.steady_state) / step if step else math.nan

    def figures(self) -> dict[str, float | None]:
        """The four figures of the paper's Table I, JSON-ready (``None`` where one does not
        exist: ``undefined`` says why)."""
        d = self.to_dict()
        return {k: d[k] for k in FIGURES}

    def reasons(self) -> dict[str, str]:
        """Why each of the four figures that does not exist does not (``figures``' ``None``)."""
        return {k: v for k, v in self.undefined.items() if k in FIGURES}

    def reasons_text(self) -> str:
        """``reasons`` on one line, ``figure: reason; ...`` ('' if every figure exists)."""
        return "; ".join(f"{k}: {v}" for k, v in self.reasons().items())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: NaN becomes ``None`` (JSON has no NaN)."""
        return {
            k: (None if isinstance(v, float) and math.isnan(v) else v)
            for k, v in asdict(self).items()
        }


#: The figures of the paper's Table I, in its order.
FIGURES = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state")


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
        """Each criterion: met or not (a figure that does not exist never meets one)."""
        return {
            "settling_time_s": m.settling_time_s < self.settling_time_s,
            "overshoot_pct": m.overshoot_pct < self.overshoot_pct,
            "steady_state_error": m.steady_state_error(target) < self.steady_state_error,
        }

    def reasons(self, m: StepMetrics, target: float) -> dict[str, str]:
        """For each criterion that failed because its figure does not exist: why."""
        out = {k: v for k, v in m.undefined.items() if k in ("settling_time_s", "overshoot_pct")}
        if math.isnan(m.steady_state_error(target)):
            out["steady_state_error"] = (
                f"the target {target:g} is the initial value: no step to measure an error of"
                if math.isfinite(m.steady_state) and target == m.initial
                else "the steady state is not a number"
            )
        return out

    def met(self, m: StepMetrics, target: float) -> bool:
        return all(self.check(m, target).values())


PAPER_CRITERIA = Criteria()


def last_per_instant(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(t, y)`` keeping the last sample of each run of equal times (``t`` in order).

    Two level frames at one instant (a delayed frame and a fresh one, with faults): the
    receiver ends up with the later one in bus order, so the series keeps that one, and
    ``step_metrics`` gets the increasing times it needs. The bench's run and ``hilbench
    metrics`` on its log both use this, so they measure the same series."""
    import numpy as np

    if t.size > 1 and not np.all(np.diff(t) > 0):
        last = np.append(np.diff(t) > 0, True)
        return t[last], y[last]
    return t, y


#: Samples per block: ``step_metrics`` works through a series a block at a time, so what it
#: allocates besides its input is a few blocks, whatever the run's length.
_BLOCK = 1 << 16

#: A final value closer to the initial one than this fraction of the response's largest
#: excursion from it is no step: the response went somewhere and came back (a latched
#: FAILSAFE that drained the tank), and figures relative to ``y_final - y_initial`` would
#: divide by rounding noise.
RETURN_TOLERANCE = 1e-6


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
    after the step, ``y_final`` to the last sample. A figure that does not exist is NaN,
    with the reason in ``StepMetrics.undefined``.
    """
    import numpy as np

    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.ndim != 1 or t.shape != y.shape:
        raise ValueError(f"t and y must be 1-D and of one length, got {t.shape} and {y.shape}")
    if t_step is not None:
        after = t >= t_step
        first = int(np.argmax(after)) if after.size else 0
        if after.size and after[first] and after[first:].all():
            t, y = t[first:], y[first:]  # views: a long series is not copied
        else:
            t, y = t[after], y[after]
    for lo in range(0, t.size, _BLOCK):
        if np.any(np.diff(t[lo : lo + _BLOCK + 1]) <= 0):
            raise ValueError("sample times must increase")
    return step_metrics_of_blocks(
        t.size,
        lambda lo, hi: (t[lo:hi], y[lo:hi]),
        t0=float(t[0] if t_step is None else t_step),
        y_initial=y_initial,
        y_final=y_final,
        settling_band=settling_band,
        rise_limits=rise_limits,
    )


def step_metrics_of_blocks(
    n: int,
    read: Callable[[int, int], tuple[np.ndarray, np.ndarray]],
    *,
    t0: float,
    y_initial: float | None = None,
    y_final: float | None = None,
    settling_band: float = 0.02,
    rise_limits: Sequence[float] = (0.1, 0.9),
) -> StepMetrics:
    """``step_metrics`` of ``n`` samples from the step on that ``read(lo, hi)`` gives as
    ``(t, y)`` arrays of samples ``lo..hi-1`` (times increasing, none before ``t0``, the step
    time). It reads them a block at a time, each block once (and the last one first, for
    the final value), so a series that is computed (``hilbench.predict``) never has to be
    in memory whole. ``step_metrics`` itself is this on slices of its arrays."""
    import numpy as np

    if n < 2:
        raise ValueError("a step response needs at least two samples after the step")
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def block(lo: int) -> tuple[np.ndarray, np.ndarray]:
        if lo not in cache:
            if len(cache) >= 2:
                del cache[min(cache)]  # blocks are read in order, but the last one first
            cache[lo] = read(lo, min(n, lo + _BLOCK))
        return cache[lo]

    last_lo = (n - 1) // _BLOCK * _BLOCK
    y0 = float(block(0)[1][0]) if y_initial is None else float(y_initial)
    yf = float(block(last_lo)[1][-1]) if y_final is None else float(y_final)
    dy = yf - y0
    lo_limit, hi_limit = rise_limits
    measurable = dy != 0 and math.isfinite(dy)
    peak, peak_t, low, high = -1.0, math.nan, math.inf, -math.inf
    cross = {lo_limit: math.nan, hi_limit: math.nan}
    prev: tuple[float, float] | None = None  # (t, s) of the sample before this block
    exit_k, exit_at, exit_next = -1, (0.0, 0.0), (0.0, 0.0)  # the band's last exit so far
    for lo in range(0, n, _BLOCK):
        t_b, y_b = block(lo)
        k = int(np.argmax(np.abs(y_b)))
        if not math.isnan(peak) and not abs(y_b[k]) <= peak:  # the first peak; NaN wins
            peak, peak_t = float(abs(y_b[k])), float(t_b[k] - t0)
        low, high = min(low, float(y_b.min())), max(high, float(y_b.max()))
        if not measurable:
            continue
        s = (y_b - y0) / dy  # 0 at the start, 1 at the final value, whatever the step's sign
        for level, at in cross.items():
            if math.isnan(at):
                cross[level] = _crossing(t_b, s, t0, level, prev, first=lo == 0)
        exit_k, exit_at, exit_next = _band_exit(
            np.abs(s - 1.0) - settling_band, t_b, t0, lo, (exit_k, exit_at, exit_next)
        )
        prev = (float(t_b[-1] - t0), s[-1])
    excursion = max(abs(high - y0), abs(low - y0))
    why = _no_step(y0, yf, dy, excursion)
    if why is not None:
        nan = math.nan
        undefined = dict.fromkeys(("rise_time_s", "settling_time_s", "overshoot_pct"), why)
        return StepMetrics(nan, nan, nan, yf, peak, peak_t, y0, undefined)
    undefined = {}
    rise = cross[hi_limit] - cross[lo_limit]
    if math.isnan(rise):
        undefined["rise_time_s"] = _never_reached(cross, lo_limit, hi_limit)
    settling = _settling(n, exit_k, exit_at, exit_next)
    if math.isnan(settling):
        undefined["settling_time_s"] = (
            f"the response is still outside the {settling_band * 100:g} % band at the last sample"
        )
    top = high if dy > 0 else low
    overshoot = max(0.0, float((top - y0) / dy) - 1.0) * 100.0
    return StepMetrics(rise, settling, overshoot, yf, peak, peak_t, y0, undefined)


def _crossing(
    t: np.ndarray,
    s: np.ndarray,
    t0: float,
    level: float,
    prev: tuple[float, float] | None,
    *,
    first: bool,
) -> float:
    """When the normalised response ``s`` of one block first reaches ``level``, interpolated
    from the sample before (``prev``: the previous block's last, as (t - t0, s)); NaN if it
    does not in this block."""
    import numpy as np

    above = np.flatnonzero(s >= level)
    if above.size == 0:
        return math.nan
    j = int(above[0])
    if j == 0 and (first or prev is None):
        return float(t[0] - t0)
    ta, sa = (float(t[j - 1] - t0), s[j - 1]) if j else prev  # type: ignore[misc]
    tb, sb = t[j] - t0, s[j]
    return float(ta + (level - sa) / (sb - sa) * (tb - ta))


_Exit = tuple[int, tuple[float, float], tuple[float, float]]


def _band_exit(err: np.ndarray, t: np.ndarray, t0: float, lo: int, last: _Exit) -> _Exit:
    """The band's last exit so far, after the block of samples ``lo..`` whose distance
    beyond the band is ``err``: (its sample, its (t - t0, err), the next sample's)."""
    import numpy as np

    exit_k, exit_at, exit_next = last
    if exit_k >= 0 and exit_k == lo - 1:  # the sample after the last exit, if it was last
        exit_next = (float(t[0] - t0), float(err[0]))
    outside = np.flatnonzero(err > 0)
    if outside.size:
        j = int(outside[-1])
        exit_k, exit_at = lo + j, (float(t[j] - t0), float(err[j]))
        if j + 1 < err.size:
            exit_next = (float(t[j + 1] - t0), float(err[j + 1]))
    return exit_k, exit_at, exit_next


def _never_reached(cross: dict[float, float], low: float, high: float) -> str:
    """Why there is no rise time: the limit the response never reached."""
    reached = high if math.isnan(cross[high]) else low
    return f"the response never reached {reached * 100:g} % of the step"


def _settling(
    n: int, exit_k: int, exit_at: tuple[float, float], exit_next: tuple[float, float]
) -> float:
    """The settling time from the band's last exit (sample ``exit_k``, -1 if none; its and
    the next sample's (t - t0, err)), interpolated; NaN if still outside at the last sample."""
    if exit_k < 0:
        return 0.0
    if exit_k == n - 1:
        return math.nan
    (ta, e0), (tb, e1) = exit_at, exit_next
    return float(ta + e0 / (e0 - e1) * (tb - ta))


def _no_step(y0: float, yf: float, dy: float, excursion: float) -> str | None:
    """Why ``y0 -> yf`` is no step to measure figures of, or None if it is one."""
    if not math.isfinite(dy):
        return f"the initial ({y0:g}) or final ({yf:g}) value is not a number"
    if dy == 0 and excursion == 0:
        return f"the response never moved from {y0:g}: a step of zero"
    if dy == 0 or abs(dy) <= RETURN_TOLERANCE * excursion:
        return (
            f"the response returned to where it started ({y0:g} -> {yf:g}): no step to measure from"
        )
    return None
