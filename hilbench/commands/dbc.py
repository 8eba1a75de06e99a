"""``hilbench dbc``: write a variant DBC derived from the bench's, for other tools and nodes.

``hilbench dbc --resolution Level=0.0005 --out level.dbc`` writes what ``hilbench run
--resolution Level=0.0005`` runs on, so nodes started by hand (``python -m plant_sim --dbc
level.dbc``), ``cantools decode`` and ``cantools monitor`` can use the same file.
``--variant NAME`` writes one of the committed variants (``dbc/variants/NAME.dbc``) as the
derivation gives it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

import pump_dbc

from ..dbc import VARIANTS, derive_dbc, write_dbc
from ..errors import ConfigError
from ..outputs import claim
from . import COMMANDS
from .options import resolution

__all__ = ["add_subparser"]


def _range(text: str) -> tuple[str, tuple[float, float]]:
    """``SIGNAL=LOW:HIGH``, e.g. ``Level=0:2.0475``."""
    name, sep, value = text.partition("=")
    low, colon, high = value.partition(":")
    try:
        pair = (float(low), float(high))
    except ValueError:
        pair = (math.nan, math.nan)
    if not (sep and colon and name.strip()) or not all(math.isfinite(v) for v in pair):
        raise argparse.ArgumentTypeError(
            f"expected SIGNAL=LOW:HIGH such as Level=0:2.0475, got {text!r}"
        )
    if pair[0] >= pair[1]:
        raise argparse.ArgumentTypeError(f"LOW must be below HIGH, got {text!r}")
    return name.strip(), pair


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "dbc",
        help=COMMANDS["dbc"],
        description="Write a DBC derived from --dbc (default dbc/pump.dbc) with the named "
        "signals at new scales: each keeps its range (or takes --range) and gets the fewest "
        "bits that carry it. The file loads strictly and carries the bench's contract.",
    )
    p.add_argument(
        "--dbc",
        default=None,
        metavar="FILE",
        help="the base DBC (default: the bench's dbc/pump.dbc)",
    )
    p.add_argument(
        "--resolution",
        type=resolution,
        action="append",
        default=None,
        metavar="SIGNAL=SCALE",
        help="a new scale for SIGNAL (repeatable)",
    )
    p.add_argument(
        "--range",
        type=_range,
        action="append",
        default=None,
        metavar="SIGNAL=LOW:HIGH",
        help="a new physical range for a SIGNAL given --resolution; the signal is "
        "then signed exactly if LOW is below its offset",
    )
    p.add_argument(
        "--variant",
        choices=sorted(VARIANTS),
        default=None,
        help="write a committed variant of dbc/variants/ instead",
    )
    p.add_argument("--out", type=Path, required=True, metavar="FILE", help="the DBC to write")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    claim(None, {"--out": args.out}, {"--dbc": Path(args.dbc or pump_dbc.DBC_PATH)})
    if args.variant is not None:
        if args.resolution or args.range:
            raise ConfigError("--variant is a complete variant: leave out --resolution and --range")
        db = VARIANTS[args.variant].derive(args.dbc)
        names = [n for n, _ in VARIANTS[args.variant].resolutions]
    else:
        if not args.resolution:
            raise ConfigError("--resolution SIGNAL=SCALE: give at least one (or --variant NAME)")
        db = derive_dbc(args.resolution, args.dbc, ranges=dict(args.range or ()))
        names = [n for n, _ in args.resolution]
    path = write_dbc(db, args.out)
    for name in names:
        message, signal = _lookup(db, name)
        unit = f" {signal.unit}" if signal.unit else ""
        print(
            f"{message}.{signal.name}: {signal.scale:g}{unit} steps, {signal.length}-bit "
            f"{'signed' if signal.is_signed else 'unsigned'}, [{signal.minimum:g}, "
            f"{signal.maximum:g}]{unit}"
        )
    print(f"wrote {path}")
    return 0


def _lookup(db: Any, name: str) -> tuple[str, Any]:
    message_name, _, signal_name = name.rpartition(".")
    for m in db.messages:
        if message_name and m.name != message_name:
            continue
        for s in m.signals:
            if s.name == signal_name:
                return m.name, s
    raise AssertionError(name)  # derive_dbc found it already
