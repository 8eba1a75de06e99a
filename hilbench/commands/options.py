"""Option groups shared by subcommands (python-can ``cli.add_bus_arguments`` style).

The scenario options are views of the settings model (``hilbench.settings``): each
``Flag`` below names the field it sets, and its type, help and default come from that
field. ``scenario_from_args`` applies them, in this order, to one base: the model's defaults
(or a preset), then ``--scenario FILE``, then ``--set PATH=VALUE``, then the flags.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

import pump_dbc
from nodekit.cli import (
    Flag,
    add_file_options,
    add_setting_flags,
    apply_assignments,
    apply_overrides,
    parse_number,
    positive_int,
    setting_overrides,
)
from nodekit.settings import SettingError

from ..errors import ConfigError
from ..faults import Fault, parse_fault
from ..settings import PRESETS, Scenario, load_scenario
from ..wire import BITRATES


def bitrate(text: str) -> int:
    """``500000``, ``500k`` or ``1M``: one of the classic CAN bitrates."""
    t = text.strip().lower()
    scale = {"k": 1_000, "m": 1_000_000}.get(t[-1:], 1)
    try:
        value = round(float(t[:-1] if scale > 1 else t) * scale)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a bitrate such as 500k, got {text!r}") from None
    if value not in BITRATES:
        raise argparse.ArgumentTypeError(f"must be one of 125k, 250k, 500k, 1M, got {text!r}")
    return value


def fault_spec(text: str) -> Fault:
    """``--fault SPEC``: see ``hilbench.faults.parse_fault`` for the grammar."""
    try:
        return parse_fault(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def resolution(text: str) -> tuple[str, float]:
    """``SIGNAL=SCALE`` (``Level=0.0005``, ``TankLevel.Level=0.0005``): a new scale > 0."""
    name, sep, value = text.partition("=")
    name = name.strip()
    if not sep or not name:
        raise argparse.ArgumentTypeError(
            f"expected SIGNAL=SCALE such as Level=0.0005, got {text!r}"
        )
    return name, parse_number(
        value, float, "SIGNAL=SCALE with a number for SCALE", lambda v: v > 0, "a scale > 0"
    )


#: (group title, flags): every scenario option of run, paper, margin and replay.
RUN_FLAGS = (
    "run",
    (
        Flag("--ecu-period", ("ecu.period_s",), "SECONDS"),
        Flag(
            "--sensor-period",
            ("sensors.level_period_s", "sensors.speed_period_s"),
            "SECONDS",
            help="level and speed sensor period, s; none: the ECU's period",
        ),
        Flag("--duration", ("run.duration_s",), "SECONDS"),
        Flag("--step-at", ("run.step_at_s",), "SECONDS"),
        Flag("--interface", ("run.interface",), "NAME"),
        Flag("--dbc", ("dbc.file",), "FILE"),
    ),
)
#: The gains and the step: one run's (``hilbench paper`` and ``margin`` take them from the
#: paper's cases instead).
GAIN_FLAGS = (
    "controller and step",
    (
        Flag("--kp", ("ecu.kp",), "GAIN"),
        Flag("--ki", ("ecu.ki",), "GAIN"),
        Flag("--kd", ("ecu.kd",), "GAIN"),
        Flag("--step", ("run.setpoint_m",), "METRES"),
        Flag("--step-from", ("run.setpoint_before_m",), "METRES"),
    ),
)
CONTROLLER_FLAGS = (
    "the ECU's task and derivative",
    (
        Flag("--ecu-phase", ("ecu.phase_s",), "SECONDS"),
        Flag("--derivative-on", ("ecu.derivative_on",), "WHAT"),
        Flag("--derivative-filter", ("ecu.derivative_filter_s",), "SECONDS"),
    ),
)
WIRE_FLAGS = (
    "wire (default: frames arrive the instant they are sent)",
    (
        Flag("--latency", ("wire.latency_s",), "SECONDS"),
        Flag("--jitter", ("wire.jitter_s",), "SECONDS"),
        Flag("--loss", ("wire.loss",), "P"),
        Flag("--seed", ("wire.seed",), "N"),
    ),
)
ACTUATOR_FLAGS = (
    "actuator and tank",
    (
        Flag("--supply", ("actuator.supply_v",), "MIN,MAX"),
        Flag("--pump-timeout", ("actuator.timeout_s",), "SECONDS"),
        Flag("--ecu-limits", ("ecu.limits_v",), "MIN,MAX"),
        Flag("--fixed-point", ("ecu.fixed_point",), "QM.N"),
        Flag("--tank-height", ("tank.height_m",), "METRES"),
        Flag("--empty-floor", ("tank.floor",), const=True),
    ),
)
FAILSAFE_FLAGS = (
    "fail-safe ECU (see firmware_sim.monitors)",
    (
        Flag(
            "--no-monitors",
            ("ecu.monitors.enabled",),
            const=False,
            help="the ECU with its E2E checks only: no deadlines, range, stuck or high-high "
            "monitors",
        ),
        Flag("--ecu-level-timeout", ("ecu.monitors.level_timeout_s",), "SECONDS"),
        Flag("--ecu-tank-height", ("ecu.monitors.tank_height_m",), "METRES"),
        Flag("--ecu-high-high", ("ecu.monitors.high_high_m",), "METRES"),
    ),
)
AUTH_FLAGS = (
    "command authentication (SecOC)",
    (Flag("--key-file", ("ecu.key_file",), "FILE"),),
)
QUANTISATION_FLAGS = (
    "quantisation (default: the DBC's resolution, an ideal sensor)",
    (
        Flag("--level-adc-bits", ("sensors.level.adc_bits",), "N"),
        Flag("--level-full-scale", ("sensors.level.full_scale_m",), "METRES"),
        Flag("--level-noise", ("sensors.level.noise_m",), "METRES"),
        Flag("--noise-seed", ("sensors.level.seed",), "N"),
    ),
)
#: ``hilbench run --realtime`` against an ECU that is already on the bus (only run takes
#: them: the other commands run the bench's own ECU).
EXTERNAL_ECU_FLAGS = (
    "the ECU under test (real time)",
    (
        Flag("--external-ecu", ("run.external_ecu",), const=True),
        Flag("--ecu-wait", ("run.ecu_wait_s",), "SECONDS"),
    ),
)
LOG_FLAGS = (
    "the log",
    (
        Flag("--log-format", ("log.format",), "FORMAT"),
        Flag("--log-start", ("log.start",), "WHEN"),
    ),
)
ALL_GROUPS = (
    RUN_FLAGS,
    GAIN_FLAGS,
    CONTROLLER_FLAGS,
    WIRE_FLAGS,
    ACTUATOR_FLAGS,
    FAILSAFE_FLAGS,
    AUTH_FLAGS,
    QUANTISATION_FLAGS,
    LOG_FLAGS,
)
#: What a command that runs the paper's cases takes: everything but a run's gains and step.
CASES_GROUPS = tuple(g for g in ALL_GROUPS if g is not GAIN_FLAGS)
#: The groups of a command that writes no run log of its own (margin, replay).
NO_LOG = (LOG_FLAGS,)


def without(
    groups: Sequence[tuple[str, Sequence[Flag]]], left_out: Sequence[tuple[str, Sequence[Flag]]]
) -> tuple[tuple[str, Sequence[Flag]], ...]:
    """``groups`` less those of ``left_out``."""
    return tuple(g for g in groups if all(g is not x for x in left_out))


def add_scenario_options(
    parser: argparse.ArgumentParser,
    *,
    base: Scenario,
    groups: Sequence[tuple[str, Sequence[Flag]]] = ALL_GROUPS,
    faults: bool = True,
    preset: str | None = None,
    positional: bool = False,
) -> None:
    """``--scenario FILE``, ``--set PATH=VALUE``, ``--show-scenario`` and the flags of
    ``groups``, with ``base``'s values as the defaults their help states. ``preset``: the
    preset this command starts from (said in the help)."""
    if positional:
        parser.add_argument(
            "scenario_file",
            nargs="?",
            type=Path,
            default=None,
            metavar="SCENARIO",
            help="a scenario file (TOML) or a run's JSON, as --scenario",
        )
    s = parser.add_argument_group(
        "scenario" + (f" (starts from the {preset!r} preset)" if preset else "")
    )
    add_file_options(
        s,
        scenario_help="a scenario file (TOML: [run], [ecu], [plant], ...; hilbench scenario "
        "--fields lists every setting) or a run's JSON: the options below override its "
        "settings",
        set_help="set any setting by its path, e.g. --set ecu.monitors.stuck_time_s=3 (repeatable)",
    )
    s.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        default=preset,
        help="start from a named preset: paper (ECU and sensors every 1 ms, the task "
        "at the sample), margin (the same, 5 s after the step), safe (the ECU's "
        "real-bus defaults: ecu.limits_v 0,24 V, a 3 m tank, high-high 1.9 m)"
        + (f" (default: {preset})" if preset else " (default: none, the model's defaults)"),
    )
    s.add_argument(
        "--show-scenario",
        action="store_true",
        help="print the effective scenario as a file that reproduces the run, and exit",
    )
    for title, flags in groups:
        g = parser.add_argument_group(title)
        add_setting_flags(g, base, flags)
        if flags is WIRE_FLAGS[1]:
            g.add_argument(
                "--bitrate",
                type=bitrate,
                default=None,
                metavar="RATE",
                help="CAN bitrate, 125k/250k/500k/1M: frames take their time on "
                "the bus and arbitrate by id (default: none, no frame time)",
            )
        if flags is FAILSAFE_FLAGS[1]:
            g.add_argument(
                "--ecu-model-check",
                type=float,
                default=None,
                metavar="METRES",
                help="arm the ECU's model check, calibrated with the run's plant: "
                "the level against the tank model driven by the measured pump "
                "speed; a residual above METRES for 0.1 s latches FAILSAFE "
                "(default: off)",
            )
        if flags is QUANTISATION_FLAGS[1]:
            g.add_argument(
                "--resolution",
                type=resolution,
                action="append",
                default=None,
                metavar="SIGNAL=SCALE",
                help="run on a DBC derived from --dbc with SIGNAL at SCALE, its "
                "range kept and its length the fewest bits for it (repeatable; "
                "e.g. Level=0.001); the derived DBC is written to OUT/variant.dbc",
            )
    if faults:
        parser.add_argument(
            "--fault",
            type=fault_spec,
            action="append",
            default=None,
            metavar="SPEC",
            help="inject a fault (repeatable; in real time the gateway applies it to the "
            "frames it forwards, in its own time, and node faults are refused): KIND:TARGET[:DELAY]"
            "[:p=P,seed=N][@[step+]START-[END]] with KIND drop, delay, crc, counter, "
            "freeze (TARGET a message) or silence, send-error (TARGET a node); e.g. "
            "drop:TankLevel@1-1.5, drop:TankLevel:p=0.2, delay:TankLevel:0.02@1-2, "
            "crc:MotorVoltage@2-2.1, freeze:TankLevel@1-3, silence:plant@1-2, "
            "send-error:ecu@1-1.1 (see hilbench.faults)",
        )


def preset_scenario(preset: str | None) -> Scenario:
    """The model's defaults, or a named preset of them."""
    return Scenario() if preset is None else Scenario().with_settings(PRESETS[preset])


def scenario_from_args(
    args: argparse.Namespace,
    *,
    preset: str | None = None,
    groups: Sequence[tuple[str, Sequence[Flag]]] = ALL_GROUPS,
) -> Scenario:
    """The scenario the options ask for: the defaults (or ``preset``), then the file, then
    ``--set``, then the flags. A wrong value is a ``ConfigError`` naming the option, or the
    file, its line and the field."""
    scenario = preset_scenario(getattr(args, "preset", preset))
    path = getattr(args, "scenario", None)
    if getattr(args, "scenario_file", None) is not None:
        if path is not None:
            raise ConfigError("give the scenario file once: as SCENARIO or as --scenario")
        path = args.scenario_file
    if path is not None:
        scenario = load_scenario(path, base=scenario)
    try:
        scenario = apply_assignments(scenario, getattr(args, "assignments", []))
        flags = [f for _, group in groups for f in group]
        scenario = apply_overrides(scenario, setting_overrides(args, flags))
        if getattr(args, "bitrate", None) is not None:
            scenario = apply_overrides(scenario, [("wire.bitrate", args.bitrate, "--bitrate")])
        if getattr(args, "ecu_model_check", None) is not None:
            try:
                scenario = scenario.with_model_check(args.ecu_model_check)
            except SettingError as err:
                raise ConfigError(f"--ecu-model-check: {err.reason}") from None
    except (ValueError, ConfigError) as err:
        raise ConfigError(str(err)) from None
    pairs = tuple(getattr(args, "resolution", None) or ())
    if pairs:
        names = [n for n, _ in pairs]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise ConfigError(f"--resolution: {', '.join(twice)} given more than once")
        merged = {**dict(scenario.dbc.resolutions), **dict(pairs)}
        scenario = scenario.with_settings([("dbc.resolutions", merged)])
    if getattr(args, "fault", None):
        scenario = scenario.with_settings([("faults", (*scenario.faults, *args.fault))])
    return scenario


def show_scenario(scenario: Scenario, command: str) -> int:
    """``--show-scenario``: the effective scenario as TOML on stdout; exit status 0."""
    sys.stdout.write(
        scenario.resolved().to_toml(
            header=f"hilbench {command}: the effective scenario (hilbench {command} --scenario "
            "FILE reruns it)"
        )
    )
    return 0


def default_jobs() -> int:
    """Both cores of a two-core machine; the runs are independent processes."""
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return os.cpu_count() or 1


def add_jobs_option(parser: argparse.ArgumentParser, *, what: str) -> None:
    """``--jobs N``: ``what`` (e.g. "runs") in parallel, one process each."""
    parser.add_argument(
        "--jobs",
        type=positive_int,
        default=default_jobs(),
        metavar="N",
        help=f"{what} in parallel, one process each (default: the cores available)",
    )


DEFAULT_OUT = Path("hilbench-out")


def add_output_options(parser: argparse.ArgumentParser, *, what: str, json_name: str) -> None:
    """``--out DIR`` and ``--json FILE`` (default ``DIR/json_name``)."""
    parser.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="DIR",
        help=f"where {what} go (default ./{DEFAULT_OUT})",
    )
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help=f"JSON result file (default DIR/{json_name})",
    )


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """``LOG`` and ``--dbc``, for the commands that read a log (metrics, dump)."""
    parser.add_argument(
        "log", type=Path, metavar="LOG", help="the log file (format from its suffix)"
    )
    parser.add_argument(
        "--dbc", default=None, metavar="FILE", help="DBC file (default: the bench's dbc/pump.dbc)"
    )


def scenario_inputs(args: argparse.Namespace, scenario: Scenario) -> dict[str, Path | None]:
    """The files a command built from ``scenario`` reads: the scenario file, the DBC and
    the SecOC key file, each named as a user gives it (for ``hilbench.outputs.claim``)."""
    file = getattr(args, "scenario", None) or getattr(args, "scenario_file", None)
    return {
        "the scenario": None if file is None else Path(file),
        "the DBC": Path(scenario.dbc.file or pump_dbc.DBC_PATH),
        "the key file": None if scenario.ecu.key_file is None else Path(scenario.ecu.key_file),
    }
