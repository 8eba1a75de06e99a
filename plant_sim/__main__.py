"""``python -m plant_sim --bus socketcan:vcan0``: the pump and tank as a process, in real time,
until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from nodekit.cli import (
    checked,
    node_main,
    parse_number,
    positive_seconds,
    volt_pair,
)

from .node import PlantNode, tank_height
from .power import supply_range, voltage_timeout
from .sensors import LevelSensorConfig


def _supply(text: str) -> tuple[float, float]:
    return volt_pair(text, supply_range)


def _height(text: str) -> float:
    return checked(tank_height, parse_number(text, float, "a tank height in metres",
                                             lambda v: True, ""))


def _timeout(text: str) -> float:
    return checked(voltage_timeout, positive_seconds(text))


def _arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("plant")
    g.add_argument("--level-period", type=positive_seconds, default=None, metavar="SECONDS",
                   help="level sensor period (default: TankLevel's DBC cycle time)")
    g.add_argument("--speed-period", type=positive_seconds, default=None, metavar="SECONDS",
                   help="tachometer period (default: PumpSpeed's DBC cycle time)")
    g.add_argument("--supply", type=_supply, default=None, metavar="MIN,MAX",
                   help="the motor's supply, V: the applied voltage is clipped to it "
                   "(default: none)")
    g.add_argument("--tank-height", type=_height, default=None, metavar="METRES",
                   help="the tank's top: the level never exceeds it, the excess spills "
                   "(default: no top)")
    g.add_argument("--empty-floor", action="store_true",
                   help="the level never goes below 0 (default: the linear model)")
    g.add_argument("--voltage-timeout", type=_timeout, default=None, metavar="SECONDS",
                   help="the pump driver's watchdog: 0 V once no valid MotorVoltage frame "
                   "has come for this long (default: hold the last voltage)")
    s = p.add_argument_group("level sensor (default: the true level, at the DBC's resolution)")
    s.add_argument("--level-adc-bits", type=int, default=None, metavar="N",
                   help="an N-bit ADC over [0, --level-full-scale) (1-32)")
    s.add_argument("--level-full-scale", type=float, default=2.0, metavar="METRES",
                   help="the ADC's full scale (default 2)")
    s.add_argument("--level-noise", type=float, default=0.0, metavar="METRES",
                   help="standard deviation of Gaussian noise before the ADC (default 0)")
    s.add_argument("--noise-seed", type=int, default=0, metavar="N",
                   help="seed of the noise (default 0)")


def _build(args: argparse.Namespace, db: Any) -> PlantNode:
    # LevelSensorConfig checks the values; its ValueError is node_main's one-line error.
    sensor = LevelSensorConfig(adc_bits=args.level_adc_bits, full_scale_m=args.level_full_scale,
                               noise_m=args.level_noise, seed=args.noise_seed)
    return PlantNode(db, level_period_s=args.level_period, speed_period_s=args.speed_period,
                     supply_v=args.supply, level_sensor=sensor,
                     tank_height_m=args.tank_height, level_floor=args.empty_floor,
                     voltage_timeout_s=args.voltage_timeout)


def main(argv: list[str] | None = None) -> int:
    return node_main("plant_sim", "The pump and the tank on a CAN bus, in real time.",
                     _arguments, _build, argv)


if __name__ == "__main__":
    sys.exit(main())
