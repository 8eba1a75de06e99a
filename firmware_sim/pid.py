"""A discrete PID with an explicit time step, as a pump MCU would run it.

``update(setpoint, measurement, dt_s)`` is one control cycle; it never reads a clock and never
skips a call (no hidden gating: the caller owns the schedule). Discretisation of eq. (9),
``v = Kp e + Ki int(e) dt + Kd de/dt``:

- integral: backward rectangle, ``I_k = I_{k-1} + Ki e_k dt`` (the current error counts at once);
- derivative: backward difference of the error (eq. (9), the default) or of the negated
  measurement (no kick on a setpoint step), optionally through a first-order low-pass
  ``Kd s / (Tf s + 1)`` discretised by backward Euler:
  ``D_k = Tf / (Tf + dt) D_{k-1} + Kd / (Tf + dt) (x_k - x_{k-1})``; with ``Tf = 0`` this is
  the plain difference ``Kd (x_k - x_{k-1}) / dt``;
- output limits with anti-windup by conditional integration: while the output is limited
  and the error would drive it further into the limit, the integral is held.

On the first call there is no previous sample, so the derivative term is zero.
"""

from __future__ import annotations

import math
import sys
from enum import Enum
from typing import NamedTuple

__all__ = ["DerivativeOn", "Pid", "PidSettings", "PidTerms", "check_pid_settings"]


class DerivativeOn(str, Enum):
    """What the derivative term differentiates."""

    ERROR = "error"  #: eq. (9): de/dt, kicks on a setpoint step
    MEASUREMENT = "measurement"  #: -dy/dt: same on a constant setpoint, no kick on a step


class PidTerms(NamedTuple):
    """One cycle's terms, for the status frame and for tests (V, V, V, V, V, m)."""

    p: float
    i: float
    d: float
    demand: float  #: p + i + d before the limits
    output: float  #: demand after the limits
    error: float
    limited: bool


class PidSettings:
    """The settings every PID of the ECU has (float or fixed point), checked once."""

    kp: float
    ki: float
    kd: float
    derivative_on: DerivativeOn
    derivative_filter_s: float
    output_min: float
    output_max: float

    def _configure(
        self,
        kp: float,
        ki: float,
        kd: float,
        derivative_on: DerivativeOn | str,
        derivative_filter_s: float,
        output_min: float,
        output_max: float,
    ) -> None:
        check_pid_settings(kp, ki, kd, derivative_filter_s, output_min, output_max)
        self.kp = float(kp)
        self.ki = float(ki)
        self.kd = float(kd)
        self.derivative_on = DerivativeOn(derivative_on)
        self._on_error = self.derivative_on is DerivativeOn.ERROR
        self.derivative_filter_s = float(derivative_filter_s)
        self.output_min = float(output_min)
        self.output_max = float(output_max)


def check_pid_settings(
    kp: float,
    ki: float,
    kd: float,
    derivative_filter_s: float,
    output_min: float,
    output_max: float,
) -> None:
    """The checks every PID of the ECU makes on its settings (float or fixed point)."""
    for name, value in (("kp", kp), ("ki", ki), ("kd", kd)):
        if not math.isfinite(value):
            raise ValueError(f"PID gain {name} must be finite, got {value!r}")
    if not (math.isfinite(derivative_filter_s) and derivative_filter_s >= 0):
        raise ValueError(
            f"derivative filter time constant must be >= 0 s, got {derivative_filter_s!r}"
        )
    if not output_min < output_max:
        raise ValueError(f"output limits must satisfy min < max, got [{output_min}, {output_max}]")


class Pid(PidSettings):
    """Positional PID: ``output = P + I + D`` limited to ``[output_min, output_max]``."""

    def __init__(
        self,
        kp: float,
        ki: float = 0.0,
        kd: float = 0.0,
        *,
        derivative_on: DerivativeOn | str = DerivativeOn.ERROR,
        derivative_filter_s: float = 0.0,
        output_min: float = -math.inf,
        output_max: float = math.inf,
    ) -> None:
        self._configure(kp, ki, kd, derivative_on, derivative_filter_s, output_min, output_max)
        self.reset()

    def reset(self) -> None:
        """Forget the integral and the derivative's memory."""
        self.integral = 0.0
        self.d_term = 0.0
        self._last_x: float | None = None  # last differentiated quantity (e or -y)

    def update(self, setpoint: float, measurement: float, dt_s: float) -> PidTerms:
        """One control cycle of ``dt_s`` seconds; returns the terms and the limited output."""
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be positive and finite, got {dt_s!r}")
        error = setpoint - measurement
        p = self.kp * error
        x = error if self._on_error else -measurement
        last_x = self._last_x
        if last_x is None or self.kd == 0.0:
            d = 0.0
        else:
            tf = self.derivative_filter_s
            d = (tf * self.d_term + self.kd * (x - last_x)) / (tf + dt_s)
        integral = self.integral + self.ki * error * dt_s
        demand = p + integral + d
        if not -_FLOAT_MAX <= demand <= _FLOAT_MAX:  # also NaN: a term overflowed
            error, p, x, d, integral, demand = self._saturated_terms(
                setpoint, measurement, dt_s, last_x
            )
        self._last_x = x
        self.d_term = d
        output = min(max(demand, self.output_min), self.output_max)
        limited = output != demand
        # Conditional integration: hold the integral while it would deepen the saturation.
        if limited and (demand - output) * error > 0:
            demand = p + self.integral + d
            if not -_FLOAT_MAX <= demand <= _FLOAT_MAX:
                demand = _saturate(_saturate(p + self.integral) + d)
            output = min(max(demand, self.output_min), self.output_max)
            limited = output != demand
        else:
            self.integral = integral
        return PidTerms(p, self.integral, d, demand, output, error, limited)

    def _saturated_terms(
        self, setpoint: float, measurement: float, dt_s: float, last_x: float | None
    ) -> tuple[float, float, float, float, float, float]:
        """The cycle's (error, p, x, d, integral, demand) with every intermediate saturated
        at the float range: the slow path, taken only when the plain one overflowed.

        Inputs near the float range (an error of 1e308, Kd/dt of 1e12) overflow to inf,
        and inf - inf is NaN: a NaN demand passes ``min``/``max`` unclamped, so the output
        was NaN (found by tests/test_fuzz.py). Saturating each product and sum instead
        keeps every term finite and the output at its limit, as a saturating MCU
        arithmetic would; the plain path is unchanged, so finite runs are bit-identical.
        """
        sat = _saturate
        error = sat(setpoint - measurement)
        p = sat(self.kp * error)
        x = error if self._on_error else -measurement
        if last_x is None or self.kd == 0.0:
            d = 0.0
        else:
            tf = self.derivative_filter_s
            memory = sat(tf / (tf + dt_s) * self.d_term)  # tf / (tf + dt) <= 1
            step = sat(sat(self.kd / (tf + dt_s)) * sat(x - last_x))
            d = sat(memory + step)
        integral = sat(self.integral + sat(self.ki * error * dt_s))
        return error, p, x, d, integral, sat(sat(p + integral) + d)


#: The largest finite float: what a saturated term is clamped to.
_FLOAT_MAX = sys.float_info.max


def _saturate(value: float) -> float:
    """``value`` clamped to the finite floats (inf to the largest float of its sign; a NaN,
    which the callers never form from finite operands, to the largest positive one)."""
    if -_FLOAT_MAX <= value <= _FLOAT_MAX:
        return value
    return math.copysign(_FLOAT_MAX, value)
