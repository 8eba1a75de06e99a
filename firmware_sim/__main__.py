"""``python -m firmware_sim --bus socketcan:vcan0 --kp 12 --ki 15 --kd 3``: the pump ECU as a
process, in real time, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from nodekit.cli import checked, node_main, positive_int, positive_metres, positive_seconds

from .ecu import EcuConfig, PumpEcu
from .fixed_pid import QFormat
from .monitors import MonitorConfig, TankModel
from .pid import DerivativeOn


def _q_format(text: str) -> str:
    return str(checked(QFormat.parse, text))


def _tank_model(text: str) -> TankModel:
    parts = text.split(",")
    try:
        if len(parts) != 3:
            raise ValueError
        area, rf, kf = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected A,RF,KF (m^2, s/m^2, rad/m^3), e.g. 0.5,0.5,1, got {text!r}") from None
    if not all(math.isfinite(v) and v > 0 for v in (area, rf, kf)):
        raise argparse.ArgumentTypeError(f"A, RF and KF must be finite and > 0, got {text!r}")
    return TankModel(area_m2=area, outlet_s_per_m2=rf, kf_rad_per_m3=kf)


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
    f = p.add_argument_group("fail-safe (see firmware_sim.monitors)")
    f.add_argument("--no-monitors", dest="monitors", action="store_false",
                   help="E2E checks only: no deadlines, range, stuck or high-high monitors")
    f.add_argument("--timeout-cycles", type=positive_int, default=5, metavar="N",
                   help="a frame times out after N of its DBC cycle times (default 5)")
    f.add_argument("--level-timeout", type=positive_seconds, default=None, metavar="SECONDS",
                   help="no good level frame for this long: FAILSAFE (default: "
                   "--timeout-cycles of TankLevel's DBC cycle time)")
    f.add_argument("--recovery-frames", type=positive_int, default=5, metavar="N",
                   help="consecutive good frames that clear a timeout or range fault (default 5)")
    f.add_argument("--tank-height", type=positive_metres, default=None, metavar="M",
                   help="plausible levels [-0.05, M] m, setpoints [0, M] m (default: no tank)")
    f.add_argument("--high-high", type=positive_metres, default=None, metavar="M",
                   help="at or above this level: 0 V, latched until a RESET (default: off)")
    f.add_argument("--speed-timeout", type=positive_seconds, default=None, metavar="SECONDS",
                   help="with --tank-model: no good speed frame for this long: DEGRADED "
                   "(default: --timeout-cycles of PumpSpeed's DBC cycle time)")
    f.add_argument("--tank-model", type=_tank_model, default=None, metavar="A,RF,KF",
                   help="arm the model check: the tank's area (m^2), outlet resistance "
                   "(s/m^2) and Kf (rad/m^3) of the paper's eq. (11) (default: off)")
    f.add_argument("--model-tolerance", type=positive_metres,
                   default=MonitorConfig.model_tolerance_m, metavar="M",
                   help="|level - model| above this for 0.1 s: FAILSAFE, latched "
                   f"(default {MonitorConfig.model_tolerance_m:g})")
    f.add_argument("--stuck-time", type=positive_seconds, default=2.0, metavar="SECONDS",
                   help="a still level while the pump runs hard this long is a stuck sensor "
                        "(default 2)")


def _build(args: argparse.Namespace, db: Any) -> PumpEcu:
    return PumpEcu(db, EcuConfig(
        kp=args.kp, ki=args.ki, kd=args.kd, period_s=args.period, phase_s=args.phase,
        derivative_on=DerivativeOn(args.derivative_on),
        derivative_filter_s=args.derivative_filter,
        voltage_min_v=args.voltage_min, voltage_max_v=args.voltage_max,
        fixed_point=args.fixed_point,
        monitors=MonitorConfig(
            enabled=args.monitors, timeout_cycles=args.timeout_cycles,
            level_timeout_s=args.level_timeout,
            recovery_frames=args.recovery_frames, tank_height_m=args.tank_height,
            high_high_m=args.high_high, stuck_time_s=args.stuck_time,
            speed_timeout_s=args.speed_timeout, tank_model=args.tank_model,
            model_tolerance_m=args.model_tolerance,
        ),
    ))


def main(argv: list[str] | None = None) -> int:
    return node_main("firmware_sim", "The pump ECU on a CAN bus, in real time.",
                     _arguments, _build, argv)


if __name__ == "__main__":
    sys.exit(main())
