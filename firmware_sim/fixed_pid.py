"""The PID of ``firmware_sim.pid`` in fixed-point integer arithmetic, as a pump MCU runs it.

Same equations, same interface (``update(setpoint, measurement, dt_s) -> PidTerms``,
``reset()``, ``integral``, ``d_term``), so ``PumpEcu`` can run either. Every value is an
integer in one Q format, ``Qm.n``: a signed word of ``w = m + n`` bits (``m`` counts the sign
bit) with ``n`` fraction bits, so one LSB is ``2**-n`` V (or m) and the range is
``[-2**(m-1), 2**(m-1) - 2**-n]``. ``Q16.16`` is an ``int32_t`` with LSB 1/65536 and range
+-32768; ``Q8.8`` an ``int16_t`` with LSB 1/256 and range +-128. Accepted: ``m, n >= 1`` and
``m + n`` = 16 or 32 (the MCU's ``int16_t`` or ``int32_t``).

What the MCU does, and how this matches it:

- **Coefficients, once** (offline, by the calibration tool or a ``constexpr``): ``Kp``,
  ``Ki dt``, ``Tf / (Tf + dt)`` and ``Kd / (Tf + dt)`` (``Kd / dt`` without a filter) are
  converted to the format with round to nearest (ties to even). One that does not fit the
  format is a ``ValueError`` naming it (the controller cannot be built in that format): at a
  1 ms period ``Kd / dt`` is 3000 for Kd 3, which fits Q16.16 (range 32768) and not Q8.8.
  They are recomputed (and checked) only if ``dt_s`` changes.
- **Inputs**: the error ``e = r - y`` (and ``-y`` for a derivative on the measurement) is
  converted with round to nearest. An MCU computes it from the raw CAN integers (1 um) with
  a multiply and a shift; the integer is the same except where a value lies within float
  rounding of a tie (a sub-LSB difference at one sample, not a drift).
- **Products** are exact in a double-width accumulator (``int64_t`` for a 32-bit format,
  ``int32_t`` for 16) and brought back to ``n`` fraction bits with round half up,
  ``(acc + 2**(n-1)) >> n`` with an arithmetic shift: C's idiom on a two's-complement MCU.
  The integral's increment and the derivative's two products are rounded once each sum.
- **Saturating arithmetic**: every result stored in a word (error, measurement, P, the
  integral, the derivative, its difference of samples, the output) is clamped to the
  format's range, as ARM's ``SSAT``/``QADD`` do, and each clamp is counted in
  ``saturations`` by where it happened: nothing wraps, and a count says it clipped.
- **Sum and limits**: ``P + I + D`` is summed in the wide accumulator (three words never
  overflow it), then limited to ``[output_min, output_max]`` (rounded inwards to the grid,
  and never beyond the format's range: a demand outside the format's range is also counted
  as an ``output`` saturation). Anti-windup is the float PID's: conditional integration.
- **Output**: the limited integer times ``2**-n`` is the voltage for the frame (exact in a
  double); the ECU encodes it like the float PID's.

``PidTerms.demand`` is the wide sum before the limits (it may lie outside the format's
range: it is a diagnostic, carried as float32).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from .pid import DerivativeOn, PidSettings, PidTerms

__all__ = ["Q_FORMAT_WORD_BITS", "FixedPid", "QFormat"]

#: The word sizes a format may have: the MCU's int16_t and int32_t.
Q_FORMAT_WORD_BITS = (16, 32)

_Q_RE = re.compile(r"[Qq](\d+)\.(\d+)")

#: Where a value can saturate (the keys of ``FixedPid.saturations``).
SATURATION_SITES = ("error", "measurement", "p", "integral", "d", "output")


@dataclass(frozen=True)
class QFormat:
    """A signed fixed-point format ``Qm.n``: ``m`` integer bits including the sign, ``n``
    fraction bits."""

    integer_bits: int
    fraction_bits: int

    def __post_init__(self) -> None:
        m, n = self.integer_bits, self.fraction_bits
        if not (m >= 1 and n >= 1 and m + n in Q_FORMAT_WORD_BITS):
            raise ValueError(
                f"fixed-point format Q{m}.{n}: need m, n >= 1 and m + n = "
                f"{' or '.join(map(str, Q_FORMAT_WORD_BITS))} bits (m counts the sign bit)"
            )

    @classmethod
    def parse(cls, text: str) -> QFormat:
        """``"Q16.16"`` -> ``QFormat(16, 16)``; anything else is a one-line ``ValueError``."""
        match = _Q_RE.fullmatch(text.strip())
        if match is None:
            raise ValueError(
                f"fixed-point format must be Qm.n, e.g. Q16.16 (signed 32-bit, 16 fraction "
                f"bits) or Q8.8, got {text!r}"
            )
        return cls(int(match.group(1)), int(match.group(2)))

    def __str__(self) -> str:
        return f"Q{self.integer_bits}.{self.fraction_bits}"

    @property
    def word_bits(self) -> int:
        return self.integer_bits + self.fraction_bits

    @property
    def min_int(self) -> int:
        return -(1 << (self.word_bits - 1))

    @property
    def max_int(self) -> int:
        return (1 << (self.word_bits - 1)) - 1

    @property
    def lsb(self) -> float:
        """One LSB, in the unit of the value."""
        return math.ldexp(1.0, -self.fraction_bits)

    def to_int(self, value: float) -> int:
        """``value`` on the format's grid, round to nearest (ties to even), not saturated."""
        return round(math.ldexp(value, self.fraction_bits))

    def to_float(self, q: int) -> float:
        return math.ldexp(q, -self.fraction_bits)


class FixedPid(PidSettings):
    """Positional PID in integer arithmetic in one Q format (see the module docstring).

    ``dt_s`` is the period the coefficients are computed for at construction (a coefficient
    that does not fit the format is a ``ValueError`` then, not at the first cycle)."""

    def __init__(
        self,
        kp: float,
        ki: float = 0.0,
        kd: float = 0.0,
        *,
        fmt: QFormat | str,
        dt_s: float,
        derivative_on: DerivativeOn | str = DerivativeOn.ERROR,
        derivative_filter_s: float = 0.0,
        output_min: float = -math.inf,
        output_max: float = math.inf,
    ) -> None:
        self._configure(kp, ki, kd, derivative_on, derivative_filter_s, output_min, output_max)
        self.fmt = QFormat.parse(fmt) if isinstance(fmt, str) else fmt
        f = self.fmt
        # Limits on the grid, rounded inwards, and never beyond the format's range.
        lo = (
            f.min_int
            if math.isinf(output_min)
            else math.ceil(math.ldexp(output_min, f.fraction_bits))
        )
        hi = (
            f.max_int
            if math.isinf(output_max)
            else math.floor(math.ldexp(output_max, f.fraction_bits))
        )
        self.output_min_q = min(max(lo, f.min_int), f.max_int)
        self.output_max_q = min(max(hi, f.min_int), f.max_int)
        if not self.output_min_q < self.output_max_q:
            raise ValueError(
                f"output limits [{output_min}, {output_max}] leave no range in {f} "
                f"(LSB {f.lsb:g}, range [{f.to_float(f.min_int):g}, {f.to_float(f.max_int):g}])"
            )
        #: Clamps to the format's range, by where they happened (lifetime counts: ``reset``
        #: keeps them).
        self.saturations = dict.fromkeys(SATURATION_SITES, 0)
        self._dt_s = math.nan
        self._coeffs: tuple[int, int, int, int] = (0, 0, 0, 0)
        self._coefficients(dt_s)
        self.reset()

    # -- coefficients -------------------------------------------------------------------

    def _coefficients(self, dt_s: float) -> tuple[int, int, int, int]:
        """``(Kp, Ki dt, Tf/(Tf+dt), Kd/(Tf+dt))`` in the format, computed once per ``dt``."""
        if dt_s == self._dt_s:
            return self._coeffs
        if not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"dt_s must be positive, got {dt_s!r}")
        tf = self.derivative_filter_s
        coeffs = []
        for name, value in (
            ("Kp", self.kp),
            ("Ki dt", self.ki * dt_s),
            ("Tf/(Tf + dt)", tf / (tf + dt_s)),
            ("Kd/(Tf + dt)" if tf else "Kd/dt", self.kd / (tf + dt_s)),
        ):
            q = self.fmt.to_int(value)
            if not self.fmt.min_int <= q <= self.fmt.max_int:
                f = self.fmt
                raise ValueError(
                    f"fixed point {f}: the PID coefficient {name} = {value:g} does not fit "
                    f"(range [{f.to_float(f.min_int):g}, {f.to_float(f.max_int):g}]): "
                    "choose a format with more integer bits"
                )
            coeffs.append(q)
        self._coeffs = (coeffs[0], coeffs[1], coeffs[2], coeffs[3])
        self._dt_s = dt_s
        return self._coeffs

    @property
    def coefficients_q(self) -> tuple[int, int, int, int]:
        """The integer coefficients of the current period: Kp, Ki dt, Tf/(Tf+dt), Kd/(Tf+dt)."""
        return self._coeffs

    # -- state --------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the integral and the derivative's memory (the saturation counts stay)."""
        self.integral_q = 0
        self.d_q = 0
        self._last_x_q: int | None = None

    @property
    def integral(self) -> float:
        return self.fmt.to_float(self.integral_q)

    @property
    def d_term(self) -> float:
        return self.fmt.to_float(self.d_q)

    @property
    def saturated(self) -> int:
        """All clamps to the format's range so far."""
        return sum(self.saturations.values())

    def _sat(self, value: int, site: str) -> int:
        f = self.fmt
        if value > f.max_int:
            self.saturations[site] += 1
            return f.max_int
        if value < f.min_int:
            self.saturations[site] += 1
            return f.min_int
        return value

    def _to_q(self, value: float, site: str) -> int:
        """A float input on the grid, saturated. A value beyond the format's range is
        clamped before it is scaled: scaling 1e308 by 2**n would overflow to inf, which no
        integer holds (an ``OverflowError`` out of the ECU, found by tests/test_fuzz.py)."""
        f = self.fmt
        if value > f.to_float(f.max_int):
            self.saturations[site] += 1
            return f.max_int
        if value < f.to_float(f.min_int):
            self.saturations[site] += 1
            return f.min_int
        return self._sat(f.to_int(value), site)

    # -- one cycle ----------------------------------------------------------------------

    def update(self, setpoint: float, measurement: float, dt_s: float) -> PidTerms:
        """One control cycle of ``dt_s`` seconds, in integers; the terms in volts."""
        kp_q, kidt_q, a_q, c_q = self._coefficients(dt_s)
        f = self.fmt
        n = f.fraction_bits
        half = 1 << (n - 1)
        sat = self._sat
        e_q = self._to_q(setpoint - measurement, "error")
        p_q = sat((kp_q * e_q + half) >> n, "p")
        x_q = e_q if self._on_error else self._to_q(-measurement, "measurement")
        if self._last_x_q is None or c_q == 0:
            d_q = 0
        else:
            dx_q = sat(x_q - self._last_x_q, "d")
            d_q = sat((a_q * self.d_q + c_q * dx_q + half) >> n, "d")
        self._last_x_q = x_q
        self.d_q = d_q
        integral_q = sat(self.integral_q + ((kidt_q * e_q + half) >> n), "integral")
        lo, hi = self.output_min_q, self.output_max_q
        demand_q = p_q + integral_q + d_q  # wide: three words never overflow the accumulator
        output_q = min(max(demand_q, lo), hi)
        limited = output_q != demand_q
        # Conditional integration, as the float PID: hold the integral while it would
        # deepen the saturation.
        if limited and (demand_q - output_q) * e_q > 0:
            demand_q = p_q + self.integral_q + d_q
            output_q = min(max(demand_q, lo), hi)
            limited = output_q != demand_q
        else:
            self.integral_q = integral_q
        if not f.min_int <= demand_q <= f.max_int:
            self.saturations["output"] += 1
        v = f.to_float
        return PidTerms(
            v(p_q), v(self.integral_q), v(d_q), v(demand_q), v(output_q), v(e_q), limited
        )
