"""``hilbench run``: one step test of the pump ECU, in virtual time or (``--realtime``) in real
time, with the same nodes and the same metrics, so the two can be compared on one setting."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from firmware_sim.safe import SAFE_HIGH_HIGH_M, SAFE_LIMITS_V, SAFE_TANK_HEIGHT_M, UNSAFE_OPTION
from nodekit import listener_note
from nodekit.busargs import add_bus_arguments, bus_flags_given, bus_from_args

from ..dbc import write_dbc
from ..errors import ConfigError
from ..outputs import claim
from ..settings import Scenario
from . import COMMANDS
from .options import (
    ALL_GROUPS,
    EXTERNAL_ECU_FLAGS,
    add_output_options,
    add_scenario_options,
    scenario_from_args,
    scenario_inputs,
    show_scenario,
)

if TYPE_CHECKING:
    from ..metrics import StepMetrics

__all__ = ["add_subparser"]

#: The real-time bus when nothing names one: python-can's virtual bus, in this process.
DEFAULT_REALTIME_BUS = "virtual:hilbench-rt"
#: run's scenario options: every command's, and those of an ECU already on the bus.
RUN_GROUPS = (*ALL_GROUPS, EXTERNAL_ECU_FLAGS)


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "run",
        help=COMMANDS["run"],
        description="Run one step test of the pump ECU: the tester steps the setpoint once the "
        "ECU runs; the plant's level is measured from the step. Virtual time by default; "
        "--realtime runs the same nodes against the clock, each in a thread on --bus; with "
        "wire options the ECU is on a bus of its own (--ecu-bus) behind a gateway that runs "
        "the wire model.",
    )
    add_scenario_options(p, base=Scenario(), positional=True, groups=RUN_GROUPS)
    r = p.add_argument_group("real time")
    lo, hi = SAFE_LIMITS_V
    r.add_argument(
        "--realtime",
        action="store_true",
        help="run against the clock. Safe by default: the ECU's settings left unset "
        f"(none) are ecu.limits_v {lo:g},{hi:g} V, ecu.monitors.tank_height_m "
        f"{SAFE_TANK_HEIGHT_M:g} m, ecu.monitors.high_high_m {SAFE_HIGH_HIGH_M:g} m "
        "(setpoints [0, high-high)); node processes stop when this process dies, the "
        "run refuses a bus with another bench's frames on it (run.busy_listen_s) and "
        "stops with exit status 3 when a node stops stepping (run.stall_timeout_s)",
    )
    r.add_argument(
        UNSAFE_OPTION,
        dest="unsafe_ideal_ecu",
        action="store_true",
        help="with --realtime: run the model's ideal ECU as the scenario gives it, no "
        "output limits but the DBC's 200 kV, no tank, no high-high unless set (what "
        "virtual time runs); a diverging loop is not stopped",
    )
    r.add_argument(
        "--bus",
        default=None,
        metavar="SPEC",
        help="with --realtime: INTERFACE[:CHANNEL][,KEY=VALUE...], or give the bus with "
        "-i/-c/-b/--bus-kwargs (default: python-can's environment and config file, else "
        f"{DEFAULT_REALTIME_BUS})",
    )
    add_bus_arguments(r, prefix="bus", what="--bus")
    r.add_argument(
        "--ecu-bus",
        default=None,
        metavar="SPEC",
        help="with --realtime and wire options: the ECU's own bus; a gateway here joins "
        "it to --bus through the wire model (default on virtual buses: CHANNEL-ecu; "
        "required on shared buses, e.g. --bus socketcan:vcan0 --ecu-bus socketcan:vcan1)",
    )
    add_bus_arguments(r, prefix="ecu", what="--ecu-bus")
    r.add_argument(
        "--attach",
        action="store_true",
        help="with --realtime: the plant and the ECU are already running on --bus "
        "(python -m plant_sim, python -m firmware_sim); run only the tester and the "
        "recorder here. The nodes' own settings apply, not the controller options",
    )
    add_output_options(p, what="the log and JSON", json_name="run.json")
    p.add_argument(
        "--log",
        type=Path,
        default=None,
        metavar="FILE",
        help="the log, in the format its suffix names: .log (candump -L text), .asc, "
        ".blf, .csv, .mf4 (needs asammdf), .trc (default: DIR/virtual.log, with "
        "--realtime DIR/realtime.log; --log-format changes the suffix)",
    )
    p.set_defaults(func=_main)


def _log_path(args: argparse.Namespace, scenario: Scenario) -> tuple[Path, Scenario]:
    """The log's path and the scenario with its ``log.format``: ``--log FILE``'s suffix
    (then a different ``--log-format`` is refused), else ``OUT/virtual.FORMAT``."""
    from ..recorder import log_format  # python-can, numpy: not for --help

    if args.log is None:
        path = scenario.log.path(args.out, "realtime" if args.realtime else "virtual")
        log_format(path, "--log-format")
        return path, scenario
    fmt = log_format(args.log, "--log")
    given = getattr(args, "setting:log-format", None)
    if given is not None and given.strip().lower().removeprefix(".") != fmt:
        raise ConfigError(
            f"--log {args.log}: its suffix says {fmt}, --log-format says {given}; give one"
        )
    return args.log, scenario.with_settings([("log.format", fmt)])


def _prediction(scenario: Scenario, attach: bool) -> tuple[StepMetrics | None, str | None]:
    """The exact discrete-time prediction of the run (``hilbench.predict``) and, where it
    does not apply, why. Attached runs, and runs against an external ECU, have no ECU
    settings of their own to predict."""
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..predict import predict_metrics, prediction_applies

    if attach:
        return None, "attached to nodes whose settings are their own"
    if scenario.run.external_ecu:
        return None, "the ECU is external: its settings are its own"
    reason = prediction_applies(scenario)
    return (None, reason) if reason else (predict_metrics(scenario), None)


def _say_listeners(*specs: str | None) -> None:
    """One line on stderr per bus that listens beyond this machine (a bad spec is the
    real-time runner's one-line error, later)."""
    for text in specs:
        try:
            note = None if text is None else listener_note(text)
        except ValueError:
            note = None
        if note is not None:
            print(f"hilbench run: {note}", file=sys.stderr)


def _choose_buses(args: argparse.Namespace, bus_flags: list[str], *, external: bool) -> None:
    """``args.bus`` and ``args.ecu_bus`` as specs, from ``--bus``/``--ecu-bus`` or python-can's
    options; the plant's bus from python-can's environment and config file if neither names
    it (said on stderr), else ``DEFAULT_REALTIME_BUS``."""
    try:
        choice = bus_from_args(
            args, args.bus, prefix="bus", default=DEFAULT_REALTIME_BUS, use_config=True
        )
        ecu = bus_from_args(
            args,
            args.ecu_bus,
            prefix="ecu",
            spec_option="--ecu-bus",
            default=None,
            use_config=False,
        )
    except ValueError as err:
        raise ConfigError(str(err)) from None
    assert choice is not None  # there is a default
    if args.attach and args.bus is None and not bus_flags and choice.note is None:
        raise ConfigError("--attach: name the bus the nodes run on with --bus SPEC or -i/-c")
    if external and args.bus is None and not bus_flags and choice.note is None:
        raise ConfigError("--external-ecu: name the bus the ECU is on with --bus SPEC or -i/-c")
    if choice.note is not None:
        print(f"hilbench run: {choice.note}", file=sys.stderr)
    args.bus = str(choice.spec)
    args.ecu_bus = None if ecu is None else str(ecu.spec)


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..reporting import run_report
    from ..results import RunRecord, write_json
    from ..scenario import run_scenario, scenario_database

    if args.realtime:  # its runners and gateway: no virtual-time run's
        from ..realtime import run_realtime, safe_scenario, side_files
    scenario = scenario_from_args(args, groups=RUN_GROUPS)
    external = scenario.run.external_ecu
    if args.realtime and not args.attach and not external and not args.unsafe_ideal_ecu:
        scenario = safe_scenario(scenario)  # what the run gets: the report and JSON say so
    if args.show_scenario:
        return show_scenario(scenario, "run")
    bus_flags = bus_flags_given(args, "bus")
    ecu_flags = bus_flags_given(args, "ecu")
    if (args.bus is not None or bus_flags) and not args.realtime:
        flag = "--bus" if args.bus is not None else bus_flags[0]
        raise ConfigError(
            f"{flag} names a real-time bus: add --realtime (virtual time uses --interface)"
        )
    if (args.ecu_bus is not None or ecu_flags) and not args.realtime:
        flag = "--ecu-bus" if args.ecu_bus is not None else ecu_flags[0]
        raise ConfigError(
            f"{flag} names a real-time bus: add --realtime (in virtual time the "
            "wire options alone put the wire between the nodes)"
        )
    if args.unsafe_ideal_ecu and not args.realtime:
        raise ConfigError(
            f"{UNSAFE_OPTION}: virtual time runs the ideal ECU already (the model's "
            "defaults; --preset safe for the real-bus ones): add --realtime"
        )
    if args.attach and not args.realtime:
        raise ConfigError("--attach joins nodes running against the clock: add --realtime")
    if external and not args.realtime:
        raise ConfigError(
            "--external-ecu (run.external_ecu): the ECU on the bus runs against the clock: "
            "add --realtime"
        )
    if args.realtime:
        _choose_buses(args, bus_flags, external=external)
    else:
        args.bus = DEFAULT_REALTIME_BUS
    if args.realtime:
        _say_listeners(args.bus, args.ecu_bus)
    if args.attach:
        scenario = scenario.with_settings([("name", "attached ECU")])
    elif external and scenario.name is None:  # a name from gains it does not have
        scenario = scenario.with_settings([("name", "external ECU")])
    out: Path = args.out
    json_path: Path = args.json or out / "run.json"
    log, scenario = _log_path(args, scenario)
    claim(
        out,
        {
            "--json": json_path,
            "the log": log,
            "the variant DBC": out / "variant.dbc" if scenario.dbc.resolutions else None,
            **(side_files(log) if args.realtime else {}),
        },
        scenario_inputs(args, scenario),
    )
    try:
        json_path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out/--json: cannot create {err.filename}: {err.strerror}") from err
    # A derived DBC goes beside the log, so `cantools decode OUT/variant.dbc < LOG` reads it
    # (and node processes get it as --dbc); a bad --resolution fails here, before any run.
    variant = (
        write_dbc(scenario_database(scenario), out / "variant.dbc")
        if scenario.dbc.resolutions
        else None
    )
    if args.realtime:
        result = run_realtime(
            scenario,
            log,
            bus=args.bus,
            attach=args.attach,
            dbc_file=variant,
            ecu_bus=args.ecu_bus,
            unsafe_ideal_ecu=args.unsafe_ideal_ecu,
        )
    else:
        result = run_scenario(scenario, log)
    predicted, why_not = prediction = _prediction(scenario, args.attach)
    record = RunRecord.from_result(
        result,
        json_path.parent,
        prediction=predicted,
        prediction_reason=why_not,
        attached=args.attach or external,
        realtime=args.realtime,
    )
    mode = {
        "realtime": args.realtime,
        "bus": args.bus if args.realtime else None,
        "attach": args.attach,
        **({"ecu": "external"} if external else {}),
        **(
            {"variant_dbc": os.path.relpath(variant.resolve(), json_path.parent.resolve())}
            if variant is not None
            else {}
        ),
        **({"ecu_bus": result.timing["ecu_bus"]} if "ecu_bus" in result.timing else {}),
    }
    write_json(json_path, result.scenario, [record], mode=mode, option="--json")
    print(run_report(result, args.realtime, prediction))
    print(f"  log: {result.log}   json: {json_path}")
    return 0
