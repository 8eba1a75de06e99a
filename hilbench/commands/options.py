"""Option types and groups shared by subcommands (python-can ``cli.add_bus_arguments`` style)."""

from __future__ import annotations

import argparse
import os
from pathlib import Path
from typing import Any

from firmware_sim import QFormat, voltage_limits
from nodekit.cli import (
    checked,
    parse_number,
    positive_metres,
    positive_seconds,
    volt_pair,
)
from plant_sim import supply_range, tank_height

from ..errors import ConfigError
from ..faults import Fault, parse_fault
from ..scenario import INTERFACES, MIN_PERIOD_S, Scenario
from ..wire import BITRATES, WireConfig


def period_seconds(text: str) -> float:
    return parse_number(text, float, "a number of seconds", lambda v: v >= MIN_PERIOD_S,
                   f"a period of at least {MIN_PERIOD_S:g} s")


def nonnegative_seconds(text: str) -> float:
    return parse_number(text, float, "a number of seconds", lambda v: v >= 0,
                   "zero or a positive number of seconds")


def bitrate(text: str) -> int:
    """``500000``, ``500k`` or ``1M``: one of the classic CAN bitrates."""
    t = text.strip().lower()
    scale = {"k": 1_000, "m": 1_000_000}.get(t[-1:], 1)
    try:
        value = round(float(t[:-1] if scale > 1 else t) * scale)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a bitrate such as 500k, got {text!r}") from None
    if value not in BITRATES:
        raise argparse.ArgumentTypeError(
            f"must be one of 125k, 250k, 500k, 1M, got {text!r}")
    return value


def fault_spec(text: str) -> Fault:
    """``--fault SPEC``: see ``hilbench.faults.parse_fault`` for the grammar."""
    return checked(parse_fault, text)


def probability(text: str) -> float:
    return parse_number(text, float, "a probability", lambda v: 0 <= v < 1, "in [0, 1)")


def nonnegative_int(text: str) -> int:
    return parse_number(text, int, "a whole number", lambda v: v >= 0, "0 or more")


def add_wire_options(parser: argparse.ArgumentParser) -> None:
    """The wire model (off unless one of these is given): see hilbench.wire."""
    g = parser.add_argument_group("wire (default: frames arrive the instant they are sent)")
    g.add_argument("--bitrate", type=bitrate, default=None, metavar="RATE",
                   help="CAN bitrate, 125k/250k/500k/1M: frames take their time on the bus "
                   "and arbitrate by id")
    g.add_argument("--latency", type=nonnegative_seconds, default=0.0, metavar="SECONDS",
                   help="fixed delay before a frame competes for the bus (default 0)")
    g.add_argument("--jitter", type=nonnegative_seconds, default=0.0, metavar="SECONDS",
                   help="added delay, uniform in [0, SECONDS], seeded (default 0)")
    g.add_argument("--loss", type=probability, default=0.0, metavar="P",
                   help="probability that a frame is lost (default 0)")
    g.add_argument("--seed", type=nonnegative_int, default=0, metavar="N",
                   help="seed of the jitter and loss draws (default 0)")


def wire_from_args(args: argparse.Namespace) -> WireConfig | None:
    """The ``WireConfig`` the options ask for, or ``None`` for no wire model."""
    if args.bitrate is None and not (args.latency or args.jitter or args.loss):
        return None
    return WireConfig(bitrate=args.bitrate, latency_s=args.latency, jitter_s=args.jitter,
                      loss=args.loss, seed=args.seed)


def supply_volts(text: str) -> tuple[float, float]:
    return volt_pair(text, supply_range)


def tank_metres(text: str) -> float:
    """A tank height in m (argparse names the option in front)."""
    return checked(tank_height, parse_number(text, float, "a tank height in metres",
                                             lambda v: True, ""))


def limit_volts(text: str) -> tuple[float, float]:
    return volt_pair(text, voltage_limits)


def q_format(text: str) -> str:
    """``Q16.16`` and the like (see firmware_sim.fixed_pid), normalised."""
    return str(checked(QFormat.parse, text))


def add_actuator_options(parser: argparse.ArgumentParser) -> None:
    """What the actuator and the ECU's arithmetic add (each off unless given)."""
    g = parser.add_argument_group(
        "actuator (default: the plant applies any voltage the DBC carries; float PID)")
    g.add_argument("--supply", type=supply_volts, default=None, metavar="MIN,MAX",
                   help="the pump's supply in V, e.g. 0,24: the plant clips the applied "
                   "voltage to it (MIN 0: no reverse, a negative command applies 0 V); "
                   "the ECU is not told (see --ecu-limits)")
    g.add_argument("--ecu-limits", type=limit_volts, default=None, metavar="MIN,MAX",
                   help="the ECU PID's output limits in V, where its anti-windup acts "
                   "(default: MotorVoltage's DBC range; a negative MIN as --ecu-limits=-24,24)")
    g.add_argument("--fixed-point", type=q_format, default=None, metavar="QM.N",
                   help="run the ECU's PID in integer arithmetic in this Q format: Q16.16 "
                   "(int32, 16 fraction bits), Q24.8, Q8.8 (int16), ...; m + n = 16 or 32")
    g.add_argument("--pump-timeout", type=period_seconds, default=None, metavar="SECONDS",
                   help="the pump driver's watchdog: no accepted voltage frame for this long "
                   "and the plant applies 0 V (default: the last voltage is held)")
    t = parser.add_argument_group("tank (default: the paper's tank, no top and no bottom)")
    t.add_argument("--tank-height", type=tank_metres, default=None, metavar="METRES",
                   help="the tank's top: the level never exceeds it, the excess spills "
                   "(counted: spilled_m3, overflow_s)")
    t.add_argument("--empty-floor", action="store_true",
                   help="the level never goes below 0 (a pump running backwards empties "
                   "the tank and then draws nothing; counted: empty_s)")
    f = parser.add_argument_group("fail-safe ECU (default: monitors on, no tank limits; "
                                  "see firmware_sim.monitors)")
    f.add_argument("--no-monitors", dest="ecu_monitors", action="store_false",
                   help="the ECU with its E2E checks only: no deadlines, range, stuck or "
                   "high-high monitors")
    f.add_argument("--ecu-level-timeout", type=period_seconds, default=None, metavar="SECONDS",
                   help="no good level frame for this long: FAILSAFE (default: 5 of the "
                   "level's cycle times)")
    f.add_argument("--ecu-tank-height", type=tank_metres, default=None, metavar="METRES",
                   help="the ECU's plausible levels [-0.05, METRES], its setpoints [0, METRES]")
    f.add_argument("--ecu-high-high", type=tank_metres, default=None, metavar="METRES",
                   help="at or above this level the ECU stops the pump, latched until a RESET")
    f.add_argument("--ecu-model-check", type=tank_metres, default=None, metavar="METRES",
                   help="arm the ECU's model check: the level against the tank model driven "
                   "by the measured pump speed; a residual above METRES for 0.1 s latches "
                   "FAILSAFE (the model is the run's plant; default: off)")



def add_controller_options(parser: argparse.ArgumentParser) -> None:
    """The ECU's controller and the step (``hilbench run`` and ``hilbench replay``, which
    builds its ECU from the same options: see ``commands.run.scenario_from_args``)."""
    g = parser.add_argument_group("controller")
    g.add_argument("--kp", type=float, default=12.0, help="proportional gain (default 12)")
    g.add_argument("--ki", type=float, default=15.0, help="integral gain (default 15)")
    g.add_argument("--kd", type=float, default=3.0, help="derivative gain (default 3)")
    g.add_argument("--ecu-phase", type=float, default=0.001, metavar="SECONDS",
                   help="when in its period the ECU's task runs, after the sensors sample "
                   "(default 0.001: in real time a sample cannot be used the instant it is "
                   "taken, so both time bases get the same 1 ms)")
    g.add_argument("--step", type=float, default=1.0, metavar="METRES",
                   help="the setpoint after the step (default 1.0)")
    g.add_argument("--step-from", type=float, default=0.0, metavar="METRES",
                   help="the setpoint until the step (default 0.0); with --attach to nodes "
                   "left at a level, that level, and a --step-at long enough to settle there")


def actuator_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The Scenario fields the actuator options ask for."""
    return {"supply_v": args.supply, "ecu_limits_v": args.ecu_limits,
            "fixed_point": args.fixed_point, "pump_timeout_s": args.pump_timeout}


def tank_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The Scenario fields the tank and fail-safe options ask for (added with the actuator
    options)."""
    return {"tank_height_m": args.tank_height, "level_floor": args.empty_floor,
            "ecu_monitors": args.ecu_monitors, "ecu_level_timeout_s": args.ecu_level_timeout,
            "ecu_tank_height_m": args.ecu_tank_height, "ecu_high_high_m": args.ecu_high_high,
            "ecu_model_tolerance_m": args.ecu_model_check}


def actuator_report(scenario: Any, plant: dict[str, Any], ecu: dict[str, Any]) -> str | None:
    """One line on what the supply and the fixed point did in a run (None if both are off):
    ``scenario`` a Scenario, ``plant``/``ecu`` the run's counters."""
    parts = []
    if scenario.supply_v is not None:
        lo, hi = scenario.supply_v
        parts.append(f"supply {lo:g}..{hi:g} V: {plant['supply_clipped_frames']} frames clipped "
                     f"({plant['supply_clipped_s']:.3f} s), cut {plant['supply_cut_high_v_s']:.3f} V s "
                     f"above, {plant['supply_cut_low_v_s']:.3f} V s below")
    if scenario.ecu_limits_v is not None:
        lo, hi = scenario.ecu_limits_v
        parts.append(f"ECU limits {lo:g}..{hi:g} V: limited {ecu['output_limited_cycles']} cycles")
    if scenario.fixed_point is not None:
        sat = {k: v for k, v in ecu["fixed_point_saturated"].items() if v}
        parts.append(f"{scenario.fixed_point}: "
                     + (", ".join(f"{k} saturated {v}x" for k, v in sat.items()) or "no saturation"))
    if scenario.tank_height_m is not None:
        parts.append(f"tank {scenario.tank_height_m:g} m: spilled {plant['spilled_m3']:.6f} m^3 "
                     f"in {plant['overflow_s']:.3f} s")
    if scenario.level_floor:
        parts.append(f"empty floor: empty {plant['empty_s']:.3f} s")
    return "; ".join(parts) or None


def default_jobs() -> int:
    """Both cores of a two-core machine; the runs are independent processes."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


DEFAULT_OUT = Path("hilbench-out")


def add_output_options(parser: argparse.ArgumentParser, *, what: str, json_name: str) -> None:
    """``--out DIR`` and ``--json FILE`` (default ``DIR/json_name``)."""
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, metavar="DIR",
                        help=f"where {what} go (default ./{DEFAULT_OUT})")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help=f"JSON result file (default DIR/{json_name})")


def add_run_options(parser: argparse.ArgumentParser, *, ecu_period_default: float) -> None:
    """Timing and bus options of a virtual-time run."""
    g = parser.add_argument_group("run")
    g.add_argument("--ecu-period", type=period_seconds, default=ecu_period_default,
                   metavar="SECONDS", help=f"ECU control period (default {ecu_period_default})")
    g.add_argument("--sensor-period", type=period_seconds, default=None, metavar="SECONDS",
                   help="level and speed sensor period (default: the ECU period, the paper preset)")
    g.add_argument("--duration", type=positive_seconds, default=10.0, metavar="SECONDS",
                   help="simulated time after the step (default 10)")
    g.add_argument("--step-at", type=nonnegative_seconds, default=0.5, metavar="SECONDS",
                   help="when the tester applies the step, once the ECU runs (default 0.5)")
    g.add_argument("--interface", choices=INTERFACES, default="hilbench",
                   help="python-can interface for virtual time (default hilbench, the lean bus)")
    g.add_argument("--dbc", default=None, metavar="FILE",
                   help="DBC file (default: the bench's dbc/pump.dbc)")


def resolution(text: str) -> tuple[str, float]:
    """``SIGNAL=SCALE`` (``Level=0.0005``, ``TankLevel.Level=0.0005``): a new scale > 0."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(
            f"expected SIGNAL=SCALE such as Level=0.0005, got {text!r}")
    return name, parse_number(value, float, "SIGNAL=SCALE with a number for SCALE",
                         lambda v: v > 0, "a scale > 0")


def adc_bits(text: str) -> int:
    return parse_number(text, int, "a whole number of bits", lambda v: 1 <= v <= 32, "from 1 to 32")


def nonnegative_metres(text: str) -> float:
    return parse_number(text, float, "a number of metres", lambda v: v >= 0, "0 or more metres")


def add_quantisation_options(parser: argparse.ArgumentParser) -> None:
    """Resolution on the bus (a variant DBC) and the level sensor's ADC and noise; all off
    unless given: see hilbench.dbc.derive_dbc and plant_sim.sensors."""
    g = parser.add_argument_group("quantisation (default: the DBC's resolution, an ideal sensor)")
    g.add_argument("--resolution", type=resolution, action="append", default=None,
                   metavar="SIGNAL=SCALE",
                   help="run on a DBC derived from --dbc with SIGNAL at SCALE, its range kept "
                   "and its length the fewest bits for it (repeatable; e.g. Level=0.001); "
                   "the derived DBC is written to OUT/variant.dbc")
    g.add_argument("--level-adc-bits", type=adc_bits, default=None, metavar="N",
                   help="the level sensor's N-bit ADC over [0, --level-full-scale) "
                   "(default: no ADC)")
    g.add_argument("--level-full-scale", type=positive_metres, default=2.0, metavar="METRES",
                   help="the ADC's full scale (default 2)")
    g.add_argument("--level-noise", type=nonnegative_metres, default=0.0, metavar="METRES",
                   help="standard deviation of Gaussian noise on the level, before the ADC "
                   "(default 0)")
    g.add_argument("--noise-seed", type=nonnegative_int, default=0, metavar="N",
                   help="seed of the level noise (default 0)")


def quantisation_from_args(args: argparse.Namespace) -> dict[str, Any]:
    """The ``Scenario`` fields the quantisation options ask for."""
    pairs = tuple(args.resolution or ())
    names = [n for n, _ in pairs]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ConfigError(f"--resolution: {', '.join(twice)} given more than once")
    return {
        "resolutions": pairs,
        "level_adc_bits": args.level_adc_bits,
        "level_full_scale_m": args.level_full_scale,
        "level_noise_m": args.level_noise,
        "noise_seed": args.noise_seed,
    }


def quantisation_settings(
    scenario: Scenario, variant: Path | None, json_dir: Path
) -> dict[str, Any]:
    """The JSON ``settings`` entries for the DBC and the quantisation fields: ``dbc`` is the
    file the run used (the derived variant relative to the JSON, if one was written)."""
    base = str(scenario.dbc) if scenario.dbc else "dbc/pump.dbc"
    out: dict[str, Any] = {
        "dbc": os.path.relpath(variant.resolve(), json_dir.resolve()) if variant else base,
    }
    if variant is not None:
        out["dbc_base"] = base
    out.update(resolutions=dict(scenario.resolutions), level_adc_bits=scenario.level_adc_bits,
               level_full_scale_m=scenario.level_full_scale_m,
               level_noise_m=scenario.level_noise_m, noise_seed=scenario.noise_seed)
    return out


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """``LOG`` and ``--dbc``, for the commands that read a log (metrics, dump)."""
    parser.add_argument("log", type=Path, metavar="LOG",
                        help="the log file (format from its suffix)")
    parser.add_argument("--dbc", default=None, metavar="FILE",
                        help="DBC file (default: the bench's dbc/pump.dbc)")
