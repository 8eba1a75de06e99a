"""``python -m plant_sim --bus socketcan:vcan0 --scenario FILE``: the pump and tank as a
process, in real time, until SIGINT/SIGTERM.

The plant takes the ``[plant]``, ``[tank]``, ``[actuator]`` and ``[sensors]`` sections of a
scenario file, the one the harness runs, and ``ecu.period_s`` (its sensors follow the ECU's
period unless ``[sensors]`` sets theirs); the options below override single settings. The bus
and the DBC are the process's own options.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from nodekit.cli import Flag, add_node_settings, node_main, node_parser, node_settings
from nodekit.retired import add_retired_options
from nodekit.settings import period, setting, validate

from .config import ActuatorConfig, SensorConfig, TankConfig, plant_kwargs
from .model import PumpTankParams

if TYPE_CHECKING:
    from .node import PlantNode


@dataclass(frozen=True)
class _EcuPeriod:
    """What the plant reads of ``[ecu]``: the period its sensors follow."""

    period_s: float | None = setting(
        None,
        "the ECU's control period, s: the sensors' "
        "period unless [sensors] sets it; none: the DBC's",
        check=period,
    )

    def __post_init__(self) -> None:
        validate(self)


@dataclass(frozen=True)
class PlantSettings:
    """The plant's sections of a scenario file."""

    plant: PumpTankParams = setting(doc="the paper's motor and tank", factory=PumpTankParams)
    tank: TankConfig = setting(doc="the tank's walls", factory=TankConfig)
    actuator: ActuatorConfig = setting(doc="the pump's power stage", factory=ActuatorConfig)
    sensors: SensorConfig = setting(doc="the sensors", factory=SensorConfig)
    ecu: _EcuPeriod = setting(doc="the ECU's period", factory=_EcuPeriod)

    def __post_init__(self) -> None:
        validate(self)


FLAGS = (
    Flag("--level-period", ("sensors.level_period_s",), "SECONDS"),
    Flag("--speed-period", ("sensors.speed_period_s",), "SECONDS"),
    Flag("--supply", ("actuator.supply_v",), "MIN,MAX"),
    Flag("--voltage-timeout", ("actuator.timeout_s",), "SECONDS"),
    Flag("--tank-height", ("tank.height_m",), "METRES"),
    Flag("--empty-floor", ("tank.floor",), const=True),
)

#: Options the plant process had, and the settings that replaced them.
RETIRED = {
    "--level-adc-bits": "sensors.level.adc_bits=N",
    "--level-full-scale": "sensors.level.full_scale_m=METRES",
    "--level-noise": "sensors.level.noise_m=METRES",
    "--noise-seed": "sensors.level.seed=N",
}


def _arguments(p: argparse.ArgumentParser) -> None:
    add_node_settings(p, PlantSettings(), FLAGS, "plant (see plant_sim.config)")
    add_retired_options(p, RETIRED)


def _build(args: argparse.Namespace, db: Any) -> PlantNode:
    from .node import PlantNode  # numpy and python-can: not for --help

    s = node_settings(args, PlantSettings(), FLAGS, borrowed={"ecu": ("period_s",)})
    return PlantNode(
        db, params=s.plant, **plant_kwargs(s.sensors, s.tank, s.actuator, s.ecu.period_s)
    )


PROG, DESCRIPTION = "plant_sim", "The pump and the tank on a CAN bus, in real time."


def build_parser() -> argparse.ArgumentParser:
    """The process's whole command line (the docs' CLI reference renders it)."""
    return node_parser(PROG, DESCRIPTION, _arguments)


def main(argv: list[str] | None = None) -> int:
    return node_main(PROG, DESCRIPTION, _arguments, _build, argv)


if __name__ == "__main__":
    sys.exit(main())
