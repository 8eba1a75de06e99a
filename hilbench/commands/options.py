"""Option types and groups shared by subcommands (python-can ``cli.add_bus_arguments`` style)."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from nodekit.cli import positive_seconds

from ..scenario import INTERFACES, MIN_PERIOD_S
from ..wire import BITRATES, WireConfig


def _number(text: str, convert: type, what: str, ok: Callable[[float], bool], need: str) -> Any:
    """Parse ``text`` with ``convert``; argparse names the option in front of the message."""
    try:
        value = convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    if not (math.isfinite(value) and ok(value)):
        raise argparse.ArgumentTypeError(f"must be {need}, got {text!r}")
    return value


def period_seconds(text: str) -> float:
    return _number(text, float, "a number of seconds", lambda v: v >= MIN_PERIOD_S,
                   f"a period of at least {MIN_PERIOD_S:g} s")


def nonnegative_seconds(text: str) -> float:
    return _number(text, float, "a number of seconds", lambda v: v >= 0,
                   "zero or a positive number of seconds")


def positive_int(text: str) -> int:
    return _number(text, int, "a whole number", lambda v: v >= 1, "at least 1")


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


def probability(text: str) -> float:
    return _number(text, float, "a probability", lambda v: 0 <= v < 1, "in [0, 1)")


def nonnegative_int(text: str) -> int:
    return _number(text, int, "a whole number", lambda v: v >= 0, "0 or more")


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
