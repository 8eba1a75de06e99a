"""``hilbench monitor``: a live terminal view of a bus that carries the bench's DBC
(``hilbench.monitor``). ``q`` or Ctrl-C quits; ``--until-idle``/``--duration`` end it
without a key, for scripts, and the last figures are printed as one line (``--json``: all
of them)."""

from __future__ import annotations

import argparse
import functools
import json
import os
import sys
from pathlib import Path
from typing import Any

from nodekit.busargs import add_bus_arguments, bus_from_args
from nodekit.oneline import positive_int, positive_seconds

from . import COMMANDS

__all__ = ["add_subparser"]


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "monitor",
        help=COMMANDS["monitor"],
        description="Watch a bus that carries the bench's DBC (a real-time run, nodes on "
        "vcan, a log replayed with canplayer or python -m can.player): the level against "
        "the setpoint, the voltage and pump speed, the ECU's state and fault bits, frames, "
        "rates and E2E errors per message, bus load and bus faults, and the step's figures "
        "(rise time, overshoot, settling) as it unfolds. q or Ctrl-C quits.",
    )
    p.add_argument(
        "--bus",
        default=None,
        metavar="SPEC",
        help="the bus, INTERFACE[:CHANNEL][,KEY=VALUE...], e.g. socketcan:vcan0 (or "
        "-i/-c/-b/--bus-kwargs; default python-can's configuration, else socketcan:vcan0)",
    )
    add_bus_arguments(p.add_argument_group("the bus (python-can's options, instead of --bus)"))
    p.add_argument(
        "--dbc", default=None, metavar="FILE", help="DBC file (default: the bench's dbc/pump.dbc)"
    )
    p.add_argument(
        "--window",
        type=positive_seconds,
        default=10.0,
        metavar="SECONDS",
        help="the plot's time span (default 10 s)",
    )
    p.add_argument(
        "--refresh",
        type=positive_int,
        default=10,
        metavar="HZ",
        help="redraws per second (default 10; every frame is decoded whatever this is)",
    )
    p.add_argument(
        "--until-idle",
        type=positive_seconds,
        default=None,
        metavar="SECONDS",
        help="quit when no frame has come for this long (for scripts)",
    )
    p.add_argument(
        "--duration",
        type=positive_seconds,
        default=None,
        metavar="SECONDS",
        help="quit after this long (for scripts)",
    )
    p.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="on exit, write the figures last shown to FILE as JSON",
    )
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    import can

    from nodekit import listener_note, open_bus
    from nodekit.cli import DEFAULT_NODE_BUS

    from ..dbc import load_dbc
    from ..errors import BusOpenError, ConfigError
    from ..monitor import BusReader, MonitorModel, summary_line
    from ..outputs import write_atomic

    try:
        choice = bus_from_args(args, args.bus, default=DEFAULT_NODE_BUS, use_config=True)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    assert choice is not None  # there is a default
    if choice.note is not None:
        print(f"hilbench monitor: {choice.note}", file=sys.stderr)
    if args.json is not None and not args.json.parent.is_dir():
        raise ConfigError(f"--json {args.json}: no such directory {args.json.parent}")
    db = load_dbc(args.dbc)
    spec = choice.spec
    bitrate = spec.options.get("bitrate")
    if bitrate is not None and not (isinstance(bitrate, int) and bitrate > 0):
        raise ConfigError(f"--bus {spec}: bitrate must be a whole number of bit/s > 0")
    note = listener_note(spec)
    if note is not None:
        print(f"hilbench monitor: {note}", file=sys.stderr)
    try:
        bus = open_bus(spec)
    except can.CanInitializationError as err:
        raise BusOpenError(str(err)) from None
    model = MonitorModel(db, bitrate=bitrate, window_s=args.window)
    reader = BusReader(bus, model).start()
    interrupted = False
    try:
        view = _watch(args, reader, str(spec))
    except KeyboardInterrupt as err:
        from ..interrupt import Terminated

        if isinstance(err, Terminated):
            raise
        interrupted = True
        view = reader.view()
    finally:
        reader.close()
        bus.shutdown()
    print(summary_line(view) + (" (Ctrl-C)" if interrupted else ""), flush=True)
    if reader.last_error is not None:
        print(f"hilbench monitor: the last error: {reader.last_error}", file=sys.stderr)
    if args.json is not None:
        data = {"bus": str(spec), **view.to_dict()}
        write_atomic(args.json, json.dumps(data, indent=2) + "\n")
    return 0


def _watch(args: argparse.Namespace, reader: Any, bus: str) -> Any:
    """The loop, drawn on the terminal's alternate screen when stdout is a terminal (keys
    read from stdin when it is one), else not drawn at all."""
    from ..monitor import render, run_monitor

    loop = functools.partial(
        run_monitor,
        reader,
        refresh_hz=args.refresh,
        until_idle_s=args.until_idle,
        duration_s=args.duration,
    )
    if not sys.stdout.isatty():
        return loop(draw=None, keys=None)
    import termios
    import tty

    from rich.console import Console
    from rich.live import Live

    console = Console()
    keys = sys.stdin.fileno() if sys.stdin.isatty() else None
    saved = termios.tcgetattr(keys) if keys is not None else None
    try:
        if keys is not None:
            tty.setcbreak(keys)
        with Live(console=console, screen=True, auto_refresh=False) as live:

            def draw(view: Any) -> None:
                try:  # the terminal's size now (it may have been resized)
                    width, height = os.get_terminal_size(sys.stdout.fileno())
                except OSError:
                    width, height = console.size
                console.size = (width, height)
                live.update(render(view, bus=bus, width=width, height=height), refresh=True)

            return loop(draw=draw, keys=keys)
    finally:
        if saved is not None and keys is not None:
            termios.tcsetattr(keys, termios.TCSADRAIN, saved)
