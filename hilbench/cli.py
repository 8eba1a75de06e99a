"""``hilbench``: the bench's command line. ``main(argv)`` takes its arguments, so tests call it."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from nodekit.cli import OneLineParser

from . import __version__
from .commands import COMMANDS
from .errors import BenchError

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="hilbench",
        description="Hardware-in-the-loop bench over CAN: pump ECU, water tank, DBC frames.",
    )
    parser.add_argument("--version", action="version", version=f"hilbench {__version__}")
    sub = parser.add_subparsers(title="commands", dest="command", required=True,
                                parser_class=OneLineParser)
    for command in COMMANDS:
        command.add_subparser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 bad input, 130 Ctrl-C, 141 broken pipe)."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except BenchError as err:
        print(f"hilbench {args.command}: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        # The reader went away (``hilbench paper | head``): say nothing more, as cat does.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt:
        print(f"hilbench {args.command}: interrupted; logs written so far are complete",
              file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
