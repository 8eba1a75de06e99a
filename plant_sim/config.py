"""The plant's settings, as sections of a scenario file (``nodekit.settings``).

``[plant]`` is ``PumpTankParams`` (the paper's symbols); the sections here add the tank's
limits, the power stage and the sensors' timing. ``python -m plant_sim --scenario FILE``
reads these sections of the same file the harness runs.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from nodekit.ranges import volt_range
from nodekit.settings import period, setting, validate

from .sensors import LevelSensorConfig

__all__ = [
    "ActuatorConfig",
    "SensorConfig",
    "TankConfig",
    "plant_kwargs",
    "sensor_periods",
    "supply_range",
    "tank_height",
    "voltage_timeout",
]


def tank_height(value: object) -> float:
    """A tank height in m as a float, or a ``ValueError`` saying what is wrong (the caller
    names the setting): a finite number > 0."""
    if not (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    ):
        raise ValueError(f"must be a finite number of metres > 0, got {value!r}")
    return float(value)


def supply_range(value: tuple[float, float]) -> tuple[float, float]:
    """A supply's ``(min, max)`` in V as floats, or a ``ValueError`` saying what is wrong
    (the caller names the setting): finite, ``min < max``, and 0 V within it."""
    lo, hi = volt_range(value)
    if not lo <= 0 <= hi:
        raise ValueError(f"must include 0 V (a supply can be switched off), got [{lo:g}, {hi:g}] V")
    return lo, hi


def voltage_timeout(value: object) -> float:
    """A pump driver's watchdog timeout in s as a float, or a ``ValueError`` saying what is
    wrong (the caller names the setting): a finite number > 0, at least 1 ns (the plant's
    time resolution)."""
    if not (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value > 0
    ):
        raise ValueError(f"must be a finite number of seconds > 0, got {value!r}")
    if round(value * 1e9) <= 0:
        raise ValueError(f"must be at least 1 ns, got {value!r} s")
    return float(value)


@dataclass(frozen=True)
class TankConfig:
    """``[tank]``: the tank's walls (both off: the paper's tank, no top and no bottom)."""

    height_m: float | None = setting(
        None,
        "the tank's top, m: the level never exceeds it, the excess spills (counted: "
        "spilled_m3, overflow_s); none: no top",
        check=tank_height,
    )
    floor: bool = setting(
        False,
        "the level never goes below 0 (a pump running backwards empties the tank and "
        "then draws nothing; counted: empty_s); false: the paper's linear model",
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class ActuatorConfig:
    """``[actuator]``: the pump's power stage (both off: any commanded voltage is applied
    and held)."""

    supply_v: tuple[float, float] | None = setting(
        None,
        "the motor's supply (min, max), V: the applied voltage is clipped to it (min 0: "
        "no reverse); the ECU is not told; none: any voltage",
        check=supply_range,
    )
    timeout_s: float | None = setting(
        None,
        "the pump driver's watchdog, s: no accepted voltage frame for this long and it "
        "applies 0 V; none: the last voltage is held",
        check=voltage_timeout,
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class SensorConfig:
    """``[sensors]``: when the plant samples, and the level sensor between the true level
    and the frame."""

    level_period_s: float | None = setting(
        None,
        "level sensor period, s; none: the ECU's period (the paper's loop samples "
        "and controls at one rate)",
        check=period,
    )
    speed_period_s: float | None = setting(
        None, "tachometer period, s; none: the ECU's period", check=period
    )
    level: LevelSensorConfig = setting(
        doc="the level sensor's ADC and noise (default: ideal)", factory=LevelSensorConfig
    )

    def __post_init__(self) -> None:
        validate(self)


def sensor_periods(
    sensors: SensorConfig, ecu_period_s: float | None
) -> tuple[float | None, float | None]:
    """(level, speed) periods the plant samples at: as set, else the ECU's period (None:
    the DBC cycle times). The one place the rule "the sensors follow the ECU" is written."""
    return (
        ecu_period_s if sensors.level_period_s is None else sensors.level_period_s,
        ecu_period_s if sensors.speed_period_s is None else sensors.speed_period_s,
    )


def plant_kwargs(
    sensors: SensorConfig, tank: TankConfig, actuator: ActuatorConfig, ecu_period_s: float | None
) -> dict[str, Any]:
    """``PlantNode`` keyword arguments from the sections (``params`` and the probe aside):
    the sections, the sensors' periods resolved (``sensor_periods``)."""
    level, speed = sensor_periods(sensors, ecu_period_s)
    sensors = dataclasses.replace(sensors, level_period_s=level, speed_period_s=speed)
    return {"sensors": sensors, "tank": tank, "actuator": actuator}
