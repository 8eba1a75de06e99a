"""``hilbench``: the bench's command line. ``main(argv)`` takes its arguments, so tests call it."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from . import __version__
from .errors import BenchError, OutputError
from .interrupt import Terminated, handling_signals
from .outputs import Session, session

__all__ = ["build_parser", "console_main", "main"]


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The whole parser; given ``argv``, only the command it names gets its options (its
    module imported), the others a line in ``hilbench --help`` (``hilbench.commands``)."""
    # Imported here, not at the top: a command's module brings numpy, scipy and cantools
    # (most of a second), and a Ctrl-C during that must reach main's handler (one line, 130).
    from nodekit.oneline import OneLineParser

    from .commands import COMMANDS, load

    parser = OneLineParser(
        prog="hilbench",
        description="Hardware-in-the-loop bench over CAN: pump ECU, water tank, DBC frames.",
    )
    parser.add_argument("--version", action="version", version=f"hilbench {__version__}")
    sub = parser.add_subparsers(
        title="commands", dest="command", required=True, parser_class=OneLineParser
    )
    # The top level has no option that takes a value: the first word is the command.
    named = None if argv is None else next((a for a in argv if not a.startswith("-")), "")
    for name, help_line in COMMANDS.items():
        if named is None or name == named:
            load(name).add_subparser(sub)
        else:
            sub.add_parser(name, help=help_line)
    return parser


def console_main() -> int:
    """``hilbench`` as a program (the console script, ``python -m hilbench``): ``main`` in a
    process whose BLAS runs in one thread (``nodekit.single_threaded_blas``: a bench's
    numerics are 4x4 products; OpenBLAS's idle threads would spin on the other core, a
    fifth of a second of CPU at start-up alone). ``main`` itself leaves the calling
    process's threads alone."""
    from nodekit.blas import single_threaded_blas

    single_threaded_blas()
    return main()


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 bad input, 3 a real-time run's node
    stopped stepping, 130 Ctrl-C, 141 broken pipe, 143 SIGTERM)."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = build_parser(argv).parse_args(argv)
    except KeyboardInterrupt:
        # Ctrl-C (or SIGTERM, handled so only later) while the command starts: nothing
        # has run, nothing was written.
        print("hilbench: interrupted while starting; nothing was run", file=sys.stderr)
        return 130
    with session() as outputs:  # the command's locks are released at its end
        return _run(args, outputs)


def _run(args: argparse.Namespace, outputs: Session) -> int:
    try:
        with handling_signals():
            return int(args.func(args))
    except BenchError as err:
        # An output that could not be written: the line also says what is whole.
        done = f" ({outputs.summary()})" if isinstance(err, OutputError) else ""
        print(f"hilbench {args.command}: error: {err}{done}", file=sys.stderr)
        return err.exit_status
    except BrokenPipeError:
        # The reader went away (``hilbench paper | head``): say nothing more, as cat does.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
    except KeyboardInterrupt as err:
        # SIGTERM is handled as Ctrl-C (hilbench.interrupt); the status says which it was.
        how, status = ("terminated", 143) if isinstance(err, Terminated) else ("interrupted", 130)
        detail = f" ({err})" if str(err) else ""
        said = "logs written so far are complete; " if outputs.logs else ""
        print(
            f"hilbench {args.command}: {how}; {said}{outputs.summary()}{detail}",
            file=sys.stderr,
        )
        return status


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
