"""The command line every node process shares: ``python -m firmware_sim``, ``python -m plant_sim``.

A node package supplies its own options and a function that builds its node from them and
the DBC; ``node_main`` adds the common ones (``--bus``, ``--dbc``, ``--duration``), opens
the bus, runs the node in real time until SIGINT/SIGTERM (or ``--duration``), shuts the bus
down and prints one JSON line with its counters and timing. Bad input is one line on
stderr and exit status 2; a signal is a clean stop, exit 0.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import can
import pump_dbc

from .blas import single_threaded_blas
from .busspec import open_bus, parse_bus_spec
from .realtime import Node, RealTimeRunner

__all__ = [
    "OneLineParser",
    "checked",
    "node_main",
    "parse_number",
    "positive_int",
    "positive_metres",
    "positive_seconds",
    "volt_pair",
]


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (naming the option) and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


# argparse types, one set for the node processes and the harness's command line alike:
# argparse puts the option's name in front of the message, so each says only what is wrong.

def parse_number(text: str, convert: Callable[[str], Any], what: str,
                 ok: Callable[[Any], bool], need: str) -> Any:
    """``convert(text)`` if it is finite and ``ok``; else ``ArgumentTypeError``: "expected
    WHAT" (not a number) or "must be NEED" (out of range)."""
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be {need}, got {text!r}")
    return value


def checked(check: Callable[[Any], Any], value: Any) -> Any:
    """``check(value)``, its ``ValueError`` (which says what is wrong) as argparse's error."""
    try:
        return check(value)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def volt_pair(text: str, check: Callable[[tuple[float, float]], tuple[float, float]]
              ) -> tuple[float, float]:
    """``MIN,MAX`` in volts, then ``check`` (a supply's or an ECU's rule) on the pair."""
    parts = text.split(",")
    try:
        if len(parts) != 2:
            raise ValueError
        pair = (float(parts[0]), float(parts[1]))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected MIN,MAX in volts, e.g. 0,24, got {text!r}") from None
    return checked(check, pair)


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    return parse_number(text, float, "a number of seconds", lambda v: v > 0,
                        "a positive number of seconds")


def positive_metres(text: str) -> float:
    """argparse type: a finite number of metres > 0."""
    return parse_number(text, float, "a number of metres", lambda v: v > 0,
                        "a positive number of metres")


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    return parse_number(text, int, "a whole number", lambda v: v >= 1, "at least 1")


def _bus_spec(text: str) -> str:
    try:
        parse_bus_spec(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def node_main(
    prog: str,
    description: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    build: Callable[[argparse.Namespace, Any], Node],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse ``argv``, build the node, run it on the bus in real time; the exit status."""
    parser = OneLineParser(prog=prog, description=description)
    parser.add_argument("--bus", type=_bus_spec, default="socketcan:vcan0", metavar="SPEC",
                        help="INTERFACE[:CHANNEL][,KEY=VALUE...] (default socketcan:vcan0)")
    parser.add_argument("--dbc", type=Path, default=pump_dbc.DBC_PATH, metavar="FILE",
                        help="DBC file (default: the bench's pump.dbc)")
    parser.add_argument("--duration", type=positive_seconds, default=None, metavar="SECONDS",
                        help="stop after this much node time (default: until SIGINT/SIGTERM)")
    add_arguments(parser)
    args = parser.parse_args(argv)
    single_threaded_blas()  # OpenBLAS's spinning threads would compete with the deadlines
    stopping = threading.Event()  # set by SIGINT/SIGTERM, from now on: a clean stop

    def stop(signum: int, frame: Any) -> None:
        stopping.set()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return _run(prog, parser, args, build, stopping)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def _run(
    prog: str,
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    build: Callable[[argparse.Namespace, Any], Node],
    stopping: threading.Event,
) -> int:
    try:
        db = pump_dbc.load(args.dbc)
    except pump_dbc.ContractError as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    try:
        node = build(args, db)
    except (ValueError, KeyError) as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    try:
        bus = open_bus(args.bus)
    except can.CanInitializationError as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    runner = RealTimeRunner(node, bus)
    runner.stop = stopping
    try:
        stats = runner.run(until_s=args.duration)
    finally:
        bus.shutdown()
    counters = getattr(node, "counters", None)
    summary = {
        "node": node.name,
        "bus": args.bus,
        "timing": stats.to_dict(),
        "counters": asdict(counters) if is_dataclass(counters) and not isinstance(counters, type)
        else None,
    }
    print(json.dumps(summary), flush=True)
    return 0
