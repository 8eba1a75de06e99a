"""The level sensor between the true level and the frame: noise, then an ADC.

What the plant puts on the bus is what a real sensor would measure: the true level plus
Gaussian noise (electrical and surface ripple, drawn from a seeded ``numpy`` generator, so
the same seed gives the same log), converted by an ideal N-bit ADC over ``[0, full scale)``.
The DBC's own scale quantises once more when the reading is encoded; with the default
``pump.dbc`` (1 um) that second step is far below any ADC's.

Off by default (no ADC, no noise): the reading is then the true level, unchanged, and
nothing is drawn from the generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nodekit.settings import nonnegative, positive, setting, validate, whole

__all__ = ["LevelSensor", "LevelSensorConfig"]

#: Normal draws taken from the generator at a time (the same stream as one at a time).
_BLOCK = 256


@dataclass(frozen=True)
class LevelSensorConfig:
    """The level sensor: ``adc_bits`` (None: no ADC), ``full_scale_m``, ``noise_m``, ``seed``.

    The ADC is ideal and mid-tread: code ``floor(h / lsb + 0.5)`` with
    ``lsb = full_scale_m / 2**adc_bits``, limited to ``0 .. 2**adc_bits - 1``, so a reading is
    a whole number of ``lsb`` in ``[0, full_scale_m - lsb]``. ``noise_m`` is the standard
    deviation of zero-mean Gaussian noise added before the ADC.
    """

    adc_bits: int | None = setting(
        None,
        "the level sensor's ADC resolution, bits, over [0, full_scale_m); none: no ADC",
        check=whole(1, 32),
    )
    #: the paper's tank runs at 0-1.1 m; 2 m leaves headroom
    full_scale_m: float = setting(2.0, "the ADC's full scale, m", check=positive)
    noise_m: float = setting(
        0.0,
        "standard deviation of Gaussian noise on the level before the ADC, m",
        check=nonnegative,
    )
    seed: int = setting(0, "seed of the level noise", check=whole(0))

    def __post_init__(self) -> None:
        validate(self)

    @property
    def ideal(self) -> bool:
        """No ADC and no noise: the reading is the true level."""
        return self.adc_bits is None and self.noise_m == 0

    @property
    def lsb_m(self) -> float | None:
        """One ADC step, m (None without an ADC)."""
        return None if self.adc_bits is None else self.full_scale_m / (1 << self.adc_bits)


class LevelSensor:
    """Reads the true level as the configured sensor would; counts nothing itself."""

    def __init__(self, config: LevelSensorConfig) -> None:
        self.config = config
        self._sigma = float(config.noise_m)
        # Here, not at the top: LevelSensorConfig is a settings section, read without numpy.
        import numpy as np

        self._rng = np.random.default_rng(config.seed) if self._sigma > 0 else None
        self._draws: list[float] = []
        self._next = 0
        self._lsb = config.lsb_m
        self._top = None if config.adc_bits is None else (1 << config.adc_bits) - 1

    def _normal(self) -> float:
        if self._next == len(self._draws):
            assert self._rng is not None
            self._draws = self._rng.standard_normal(_BLOCK).tolist()
            self._next = 0
        value = self._draws[self._next]
        self._next += 1
        return value

    def read(self, level_m: float) -> tuple[float, bool]:
        """The reading for a true level, and whether the ADC saturated at an end of its range."""
        value = level_m
        if self._rng is not None:
            value += self._sigma * self._normal()
        if self._lsb is None or self._top is None:
            return value, False
        x = value / self._lsb + 0.5
        if not x < self._top + 1:  # above the range, or NaN: full scale, as a railed ADC
            return self._top * self._lsb, True
        if x < 0:
            return 0.0, True
        return math.floor(x) * self._lsb, False
