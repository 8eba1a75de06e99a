"""The plant's settings, as sections of a scenario file (``nodekit.settings``).

``[plant]`` is ``PumpTankParams`` (the paper's symbols); the sections here add the tank's
limits, the power stage and the sensors' timing. ``python -m plant_sim --scenario FILE``
reads these sections of the same file the harness runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from nodekit.settings import period, setting, validate

from .node import tank_height
from .power import supply_range, voltage_timeout
from .sensors import LevelSensorConfig

__all__ = ["ActuatorConfig", "SensorConfig", "TankConfig", "plant_kwargs", "sensor_periods"]

@dataclass(frozen=True)
class TankConfig:
    """``[tank]``: the tank's walls (both off: the paper's tank, no top and no bottom)."""

    height_m: float | None = setting(
        None, "the tank's top, m: the level never exceeds it, the excess spills (counted: "
        "spilled_m3, overflow_s); none: no top", check=tank_height)
    floor: bool = setting(
        False, "the level never goes below 0 (a pump running backwards empties the tank and "
        "then draws nothing; counted: empty_s); false: the paper's linear model")

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class ActuatorConfig:
    """``[actuator]``: the pump's power stage (both off: any commanded voltage is applied
    and held)."""

    supply_v: tuple[float, float] | None = setting(
        None, "the motor's supply (min, max), V: the applied voltage is clipped to it (min 0: "
        "no reverse); the ECU is not told; none: any voltage", check=supply_range)
    timeout_s: float | None = setting(
        None, "the pump driver's watchdog, s: no accepted voltage frame for this long and it "
        "applies 0 V; none: the last voltage is held", check=voltage_timeout)

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class SensorConfig:
    """``[sensors]``: when the plant samples, and the level sensor between the true level
    and the frame."""

    level_period_s: float | None = setting(
        None, "level sensor period, s; none: the ECU's period (the paper's loop samples "
        "and controls at one rate)", check=period)
    speed_period_s: float | None = setting(
        None, "tachometer period, s; none: the ECU's period", check=period)
    level: LevelSensorConfig = setting(
        doc="the level sensor's ADC and noise (default: ideal)", factory=LevelSensorConfig)

    def __post_init__(self) -> None:
        validate(self)


def sensor_periods(sensors: SensorConfig, ecu_period_s: float | None) -> tuple[float | None,
                                                                                float | None]:
    """(level, speed) periods the plant samples at: as set, else the ECU's period (None:
    the DBC cycle times). The one place the rule "the sensors follow the ECU" is written."""
    return (ecu_period_s if sensors.level_period_s is None else sensors.level_period_s,
            ecu_period_s if sensors.speed_period_s is None else sensors.speed_period_s)


def plant_kwargs(sensors: SensorConfig, tank: TankConfig, actuator: ActuatorConfig,
                 ecu_period_s: float | None) -> dict[str, Any]:
    """``PlantNode`` keyword arguments from the sections (``params`` and the probe aside)."""
    level, speed = sensor_periods(sensors, ecu_period_s)
    return {"level_period_s": level, "speed_period_s": speed, "supply_v": actuator.supply_v,
            "level_sensor": sensors.level, "tank_height_m": tank.height_m,
            "level_floor": tank.floor, "voltage_timeout_s": actuator.timeout_s}
