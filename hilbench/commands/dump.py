"""``hilbench dump LOG``: every frame of a CAN log, decoded, one greppable line each.

A line is ``TIME  ID  MESSAGE  Signal=value unit ...`` (choices by name: ``State=RUN``); a
frame that does not decode is shown, never hidden, as ``TIME  ID  MESSAGE|?  NOT DECODED
(reason)  data=HEX``, and a protected frame the E2E check flags (a counter gap, a repeat)
carries ``e2e=STATUS``. The problems summary goes to stderr at the end, so ``grep`` and
``head`` on stdout see frames only. The log is read with ``hilbench.logs.read_log``, the one
reader, so dump shows exactly what ``hilbench metrics`` measured.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, Any

from ..dbc import load_dbc, message_named
from . import COMMANDS
from .options import add_log_arguments

if TYPE_CHECKING:
    from cantools.database.can import Database, Signal

    from ..logs import LogFrame

__all__ = ["add_subparser", "dump_lines"]

#: Lines written to stdout at once (one write per line costs more than the formatting).
_CHUNK = 2000


def add_subparser(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "dump",
        help=COMMANDS["dump"],
        description="Print every frame of a CAN log (candump -L text .log, or .asc, .blf, "
        ".csv, .trc) decoded with the DBC, one greppable line each: time, id, message, "
        "signals with units (choices by name). Frames that do not decode are shown with "
        "their data and the reason (NOT DECODED); the problems summary goes to stderr.",
    )
    add_log_arguments(p)
    p.add_argument(
        "--name",
        nargs="+",
        action="extend",
        default=None,
        metavar="MESSAGE",
        help="only these messages (repeatable; put LOG first: dump LOG --name A B)",
    )
    p.add_argument("--undecoded", action="store_true", help="only the frames that do not decode")
    p.set_defaults(func=_main)


def _signal_format(signal: Signal) -> Callable[[Any], str]:
    """``value -> "Name=text[ unit]"`` for one signal: choices by name, a scaled integer
    with as many decimals as its scale has (a 1e-6 m level: 6), a float signal to 7
    significant digits (its 32 bits hold no more)."""
    unit = f" {signal.unit}" if signal.unit else ""
    name = signal.name
    choices = {int(k): str(v) for k, v in (signal.choices or {}).items()}
    scale = float(signal.scale)
    if signal.is_float:
        return lambda v: f"{name}={v:.7g}{unit}"
    if scale == int(scale) and float(signal.offset) == int(signal.offset):
        if choices:
            return lambda v: f"{name}={choices.get(int(v), int(v))}{unit}"
        return lambda v: f"{name}={int(v)}{unit}"
    digits = max(0, -math.floor(math.log10(abs(scale)) + 1e-9)) if scale else 6
    fmt = f"{{}}={{:.{digits}f}}{{}}"
    return lambda v: fmt.format(name, v, unit)


def _formatters(db: Database) -> dict[str, list[tuple[str, Callable[[Any], str]]]]:
    return {m.name: [(s.name, _signal_format(s)) for s in m.signals] for m in db.messages}


def dump_lines(
    frames: Iterable[LogFrame],
    db: Database,
    names: Iterable[str] | None = None,
    undecoded_only: bool = False,
) -> Iterator[str]:
    """The dump's lines, one per frame of ``frames`` (only messages ``names``, if given):
    a ``scan_log`` streams them, so a log of any length is dumped in bounded memory."""
    fmt = _formatters(db)
    wanted = None if names is None else set(names)
    for f in frames:
        if wanted is not None and f.name not in wanted:
            continue
        if undecoded_only and f.problem is None:
            continue
        yield _line(f, fmt)


def _line(f: LogFrame, fmt: dict[str, list[tuple[str, Callable[[Any], str]]]]) -> str:
    head = f"{f.t:.6f}  {f.id_text:>8}  {f.name or '?':16}"
    if f.values is None:
        return f"{head}  NOT DECODED ({f.problem})  data={f.data.hex().upper() or '-'}"
    values = f.values
    body = "  ".join(show(values[s]) for s, show in fmt[f.name or ""] if s in values)
    if f.e2e is not None and f.e2e not in ("ok", "initial"):
        body += f"  e2e={f.e2e}"
    return f"{head}  {body}"


def _main(args: argparse.Namespace) -> int:
    from ..logs import scan_log  # numpy and python-can: not for --help

    db = load_dbc(args.dbc)
    for name in args.name or ():
        message_named(db, name, "--name")
    scan = scan_log(args.log, db)
    log = scan.log
    started = time.perf_counter()
    out = sys.stdout
    chunk: list[str] = []
    shown = 0
    for line in dump_lines(scan, db, args.name, args.undecoded):
        chunk.append(line)
        if len(chunk) == _CHUNK:
            out.write("\n".join(chunk) + "\n")
            shown += len(chunk)
            chunk.clear()
    if chunk:
        out.write("\n".join(chunk) + "\n")
        shown += len(chunk)
    out.flush()
    seconds = time.perf_counter() - started
    not_decoded = sum(log.undecodable.values())
    problems = log.problems()
    print(
        f"hilbench dump: {args.log}: {shown} of {log.frame_count} frames shown "
        f"(read in {seconds:.2f} s, {log.frame_count / max(seconds, 1e-9):.0f} frames/s), "
        f"{not_decoded} not decoded; problems: {'none' if not problems else len(problems)}",
        file=sys.stderr,
    )
    for p in problems:
        print(f"  {p}", file=sys.stderr)
    return 0
