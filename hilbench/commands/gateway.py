"""``hilbench gateway`` (also ``python -m hilbench gateway``): the wire model between two real
buses, e.g. ``--from socketcan:vcan0 --to socketcan:vcan1``, until SIGINT/SIGTERM."""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any

from nodekit import listener_note
from nodekit.busargs import add_bus_arguments, bus_from_args
from nodekit.cli import positive_seconds

from ..errors import ConfigError
from ..faults import GatewayFaults
from ..outputs import claim, write_atomic
from ..settings import Scenario, scenario_database
from . import COMMANDS
from .options import WIRE_FLAGS, add_scenario_options, scenario_from_args, scenario_inputs

__all__ = ["add_subparser"]


#: The longest ``--duration``: the gateway counts its time in integer nanoseconds, and a
#: billion seconds (32 years) is "until stopped" for any bench; 1e308 s has no nanosecond.
MAX_DURATION_S = 1e9


def _duration(text: str) -> float:
    """``--duration``: positive seconds, at most ``MAX_DURATION_S``."""
    value = positive_seconds(text)
    if value > MAX_DURATION_S:
        raise argparse.ArgumentTypeError(
            f"must be at most {MAX_DURATION_S:g} s (leave it out to run until stopped), "
            f"got {text!r}"
        )
    return value


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "gateway",
        help=COMMANDS["gateway"],
        description="Forward every frame between two python-can buses through the wire model "
        "(hilbench.wire): frame time at --bitrate, arbitration by id, --latency, --jitter, "
        "--loss, seeded, and --fault on the frames it forwards (windows from its start). Runs "
        "until SIGINT/SIGTERM (or --duration), then prints what it did: frames per "
        "direction, lost, bus load, the delay it added against the model's, and the faults.",
    )
    p.add_argument(
        "--from",
        dest="side_a",
        default=None,
        metavar="SPEC",
        help="one bus, INTERFACE[:CHANNEL][,KEY=VALUE...], e.g. socketcan:vcan0 (or "
        "--from-interface/--from-channel/...)",
    )
    p.add_argument(
        "--to",
        dest="side_b",
        default=None,
        metavar="SPEC",
        help="the other bus, e.g. socketcan:vcan1 (frames go both ways; or "
        "--to-interface/--to-channel/...)",
    )
    for side, option in (("from", "--from"), ("to", "--to")):
        add_bus_arguments(
            p.add_argument_group(f"the {option} bus (python-can's options, instead of {option})"),
            prefix=side,
            what=option,
        )
    p.add_argument(
        "--duration",
        type=_duration,
        default=None,
        metavar="SECONDS",
        help="stop after this long (default: until SIGINT/SIGTERM)",
    )
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write the summary as JSON to FILE",
    )
    add_scenario_options(p, base=Scenario(), groups=(WIRE_FLAGS,))
    p.set_defaults(func=_main)


def _sides(args: argparse.Namespace) -> list[str]:
    """Each side's spec, from ``--from``/``--to`` or python-can's options of that side (two
    buses: python-can's environment and config file, which name one, are not read)."""
    specs = []
    for side, option, text in (("from", "--from", args.side_a), ("to", "--to", args.side_b)):
        try:
            choice = bus_from_args(
                args, text, prefix=side, spec_option=option, default=None, use_config=False
            )
        except ValueError as err:
            raise ConfigError(str(err)) from None
        if choice is None:
            raise ConfigError(
                f"{option}: name this bus, as {option} SPEC or {option}-interface NAME "
                f"{option}-channel CHANNEL"
            )
        specs.append(str(choice.spec))
    return specs


def _main(args: argparse.Namespace) -> int:
    # Imported here: the command's --help needs none of this (numpy, scipy, cantools,
    # python-can), only a run does.
    from ..gateway import Gateway, gateway_specs, open_gateway_bus, summary_lines
    from ..reporting import fault_lines

    a, b = gateway_specs(*_sides(args), options=("--from", "--to"))
    for spec, option in ((a, "--from"), (b, "--to")):
        if spec.interface == "virtual":
            raise ConfigError(
                f"{option} {spec}: python-can's virtual bus is seen only inside one "
                "process; a gateway process needs shared buses (socketcan:vcan0, "
                "remote:ws://...)"
            )
    scenario = scenario_from_args(args, groups=(WIRE_FLAGS,))
    if args.show_scenario:
        from .options import show_scenario

        return show_scenario(scenario, "gateway")
    config = scenario.wire
    faults = None
    if scenario.faults:
        steps = [f.spec() for f in scenario.faults if f.after_step]
        if steps:
            raise ConfigError(
                f"--fault {steps[0]}: a gateway on its own sees no setpoint step; "
                "give the window in seconds from its start (START-END)"
            )
        try:
            faults = GatewayFaults(scenario.faults, scenario_database(scenario))
        except ValueError as err:
            raise ConfigError(f"--fault {err}") from None
    if args.json is not None and not args.json.parent.is_dir():
        raise ConfigError(f"--json {args.json}: no such directory {args.json.parent}")
    claim(None, {"--json": args.json}, scenario_inputs(args, scenario))
    for spec in (a, b):
        note = listener_note(spec)
        if note is not None:
            print(f"hilbench gateway: {note}", file=sys.stderr)
    bus_a = open_gateway_bus(a)
    try:
        bus_b = open_gateway_bus(b)
    except BaseException:
        bus_a.shutdown()
        raise
    gateway = Gateway(bus_a, bus_b, config, names=(str(a), str(b)), faults=faults)

    def stop(signum: int, frame: Any) -> None:
        gateway.stop.set()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        thread = threading.Thread(
            target=gateway.run, kwargs={"until_s": args.duration}, name="gateway", daemon=True
        )
        thread.start()
        while thread.is_alive():  # the main thread stays free for the signals
            thread.join(timeout=0.2)
    finally:
        gateway.stop.set()
        for s, handler in previous.items():
            signal.signal(s, handler)
        bus_a.shutdown()
        bus_b.shutdown()
    report = [] if faults is None else faults.report()
    print(
        "\n".join([*summary_lines(gateway.stats, gateway.wire), *fault_lines(report)]), flush=True
    )
    if args.json is not None:
        settings = {
            "from": str(a),
            "to": str(b),
            "wire": None if config is None else scenario.to_dict()["wire"],
        }
        write_atomic(
            args.json,
            json.dumps(
                {
                    "settings": settings,
                    "gateway": gateway.stats.to_dict(gateway.wire),
                    **({"faults": report} if faults is not None else {}),
                },
                indent=2,
            )
            + "\n",
        )
    return 0
