"""``python -m firmware_sim --bus socketcan:vcan0 --kp 12 --ki 15 --kd 3``: the pump ECU as a
process, in real time, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from nodekit.cli import node_main, positive_seconds

from .ecu import EcuConfig, PumpEcu
from .fixed_pid import QFormat
from .pid import DerivativeOn


def _q_format(text: str) -> str:
    try:
        return str(QFormat.parse(text))
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def _arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ECU")
    g.add_argument("--kp", type=float, default=12.0, help="proportional gain (default 12)")
    g.add_argument("--ki", type=float, default=15.0, help="integral gain (default 15)")
    g.add_argument("--kd", type=float, default=3.0, help="derivative gain (default 3)")
    g.add_argument("--period", type=positive_seconds, default=None, metavar="SECONDS",
                   help="control period (default: MotorVoltage's DBC cycle time)")
    g.add_argument("--phase", type=float, default=0.0, metavar="SECONDS",
                   help="when in its period the control task runs (default 0)")
    g.add_argument("--derivative-on", choices=[d.value for d in DerivativeOn],
                   default=DerivativeOn.ERROR.value, help="what the D term differentiates")
    g.add_argument("--derivative-filter", type=float, default=0.0, metavar="SECONDS",
                   help="D-term low-pass time constant (default 0: none)")
    g.add_argument("--voltage-min", type=float, default=None, metavar="V")
    g.add_argument("--voltage-max", type=float, default=None, metavar="V")
    g.add_argument("--fixed-point", type=_q_format, default=None, metavar="QM.N",
                   help="run the PID in integer arithmetic in this Q format, e.g. Q16.16")


def _build(args: argparse.Namespace, db: Any) -> PumpEcu:
    return PumpEcu(db, EcuConfig(
        kp=args.kp, ki=args.ki, kd=args.kd, period_s=args.period, phase_s=args.phase,
        derivative_on=DerivativeOn(args.derivative_on),
        derivative_filter_s=args.derivative_filter,
        voltage_min_v=args.voltage_min, voltage_max_v=args.voltage_max,
        fixed_point=args.fixed_point,
    ))


def main(argv: list[str] | None = None) -> int:
    return node_main("firmware_sim", "The pump ECU on a CAN bus, in real time.",
                     _arguments, _build, argv)


if __name__ == "__main__":
    sys.exit(main())
