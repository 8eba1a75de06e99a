"""The ECU's safe defaults on a real bus: a 24 V pump in the paper's tank.

The model's defaults are the paper's ideal controller: output limited only by the DBC's
range of ``MotorVoltage.Voltage`` (200 kV) and no tank (no level range, no high-high). That
is what reproduces Table I in virtual time; against the clock, on a bus other programs can
reach, a loop that diverges would command kilovolts and fill the tank without anything
tripping. So wherever a real bus is involved (``python -m firmware_sim``, ``hilbench run
--realtime``, the ``bench`` fixture in real time) every such setting left unset (``none``)
takes the value below; ``--unsafe-ideal-ecu`` (``unsafe_ideal_ecu=True``) keeps the ideal
ECU. The numbers:

- ``ecu.limits_v = 0,24``: a 24 V pump driven one way (no reverse). The paper's motor
  (``plant_sim.model``: R 1 ohm, Kt 0.1, b 0.1, Ke 0.01) turns 0.99 rad/s per volt, which
  with Kf 1 and Rf 0.5 holds 1 m with 2.02 V: 24 V is twelve times the 1 m setpoint's
  steady voltage, room for every Table I controller, and holds at most 11.9 m.
- ``ecu.monitors.tank_height_m = 3``: the tank the fault matrix uses (twice the highest
  peak of the paper's cases, 1.49 m). Levels outside [-0.05, 3] m are implausible.
- ``ecu.monitors.high_high_m = 1.9`` (or the tank's height if that is lower): measured,
  not guessed (``tools/tank_high_high.py``): after a trip the motor runs down and the level
  still rises by up to 0.86 m, so 1.9 m keeps every paper controller inside a 3 m tank.
- The setpoint range follows: AUTO accepts setpoints in [0 m, high-high), others are
  refused and counted (``FaultSetpointRange``).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from nodekit.settings import SettingError

__all__ = [
    "SAFE_HIGH_HIGH_M",
    "SAFE_LIMITS_V",
    "SAFE_SETTINGS",
    "SAFE_TANK_HEIGHT_M",
    "UNSAFE_OPTION",
    "with_safe_defaults",
]

SAFE_LIMITS_V = (0.0, 24.0)
SAFE_TANK_HEIGHT_M = 3.0
SAFE_HIGH_HIGH_M = 1.9
#: The option that keeps the ideal, unlimited ECU in real time (its name says what it is).
UNSAFE_OPTION = "--unsafe-ideal-ecu"
#: The same numbers as settings paths (the ``safe`` preset of ``hilbench.settings``).
SAFE_SETTINGS: tuple[tuple[str, Any], ...] = (
    ("ecu.limits_v", SAFE_LIMITS_V),
    ("ecu.monitors.tank_height_m", SAFE_TANK_HEIGHT_M),
    ("ecu.monitors.high_high_m", SAFE_HIGH_HIGH_M),
)


def with_safe_defaults(config: Any) -> Any:
    """``config`` (an ``EcuConfig``) with each of the output limits, the tank's height and
    the high-high level that is unset (``None``) given its safe value; set ones are kept.
    High-high defaults to ``SAFE_HIGH_HIGH_M``, or to the tank's height if that is lower."""
    m = config.monitors
    tank = SAFE_TANK_HEIGHT_M if m.tank_height_m is None else m.tank_height_m
    high_high = min(SAFE_HIGH_HIGH_M, tank) if m.high_high_m is None else m.high_high_m
    try:
        monitors = dataclasses.replace(m, tank_height_m=tank, high_high_m=high_high)
    except SettingError as err:  # a high-high set above the safe default tank
        raise SettingError(
            f"ecu.monitors.{err.path}", f"{err.reason} (the safe default; set the tank's height)"
        ) from None
    limits = SAFE_LIMITS_V if config.limits_v is None else config.limits_v
    return dataclasses.replace(config, limits_v=limits, monitors=monitors)
