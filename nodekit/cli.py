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

__all__ = ["OneLineParser", "node_main", "positive_seconds", "volt_range"]


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (naming the option) and exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


def positive_seconds(text: str) -> float:
    """argparse type: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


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



def volt_range(value: Any) -> tuple[float, float]:
    """``(min, max)`` in V as floats from any pair, or a ``ValueError`` saying what is wrong
    (the caller names the setting): two finite numbers with ``min < max``. The ECU's output
    limits and the plant's supply are both such a range."""
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"must be two numbers (min, max) in V, got {value!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise ValueError(f"must be finite with min < max, got [{lo:g}, {hi:g}] V")
    return lo, hi
