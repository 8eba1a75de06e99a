"""The command line every node process shares: ``python -m firmware_sim``, ``python -m plant_sim``.

A node package supplies its own options and a function that builds its node from them and
the DBC; ``node_main`` adds the common ones (``--bus``, ``--dbc``, ``--duration``), opens
the bus, runs the node in real time until SIGINT/SIGTERM (or ``--duration``), shuts the bus
down and prints one JSON line with its counters and timing. One JSON line before that, after
the first step, says the node is running (``started_wall_s``: the wall-clock time of its
time 0), for a script that waits on it. Bad input is one line on
stderr and exit status 2; a signal is a clean stop, exit 0.

``--supervised`` (what the harness starts its nodes with): the node stops, cleanly, when the
process that started it dies, even by ``kill -9``: on Linux the kernel sends it SIGTERM
(``prctl(PR_SET_PDEATHSIG)``), and everywhere the node stops at EOF on its stdin (the
parent holds the pipe's other end; the kernel closes it when the parent dies). Nodes started
by hand (``python -m firmware_sim ... &``) are left alone.
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import dataclasses
import json
import os
import signal
import sys
import threading
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any

import pump_dbc

from . import settings
from .blas import single_threaded_blas
from .busargs import add_bus_arguments, bus_from_args
from .busspec import listener_note, open_bus, parse_bus_spec
from .kerneldrops import kernel_drops
from .oneline import OneLineParser, parse_number, positive_int, positive_seconds
from .realtime import Node, RealTimeRunner, RuntimeConfig

__all__ = [
    "OneLineParser",
    "node_main",
    "node_parser",
    "parse_number",
    "positive_int",
    "positive_seconds",
]


#: The bus a node process opens when nothing names one (``--bus``, the options, python-can's
#: environment or config file).
DEFAULT_NODE_BUS = "socketcan:vcan0"


def _bus_spec(text: str) -> str:
    try:
        parse_bus_spec(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def node_parser(
    prog: str, description: str, add_arguments: Callable[[argparse.ArgumentParser], None]
) -> argparse.ArgumentParser:
    """A node process's whole parser: the common options, then the node's own
    (``add_arguments``). The docs' CLI reference renders it."""
    parser = OneLineParser(prog=prog, description=description)
    parser.add_argument(
        "--bus",
        type=_bus_spec,
        default=None,
        metavar="SPEC",
        help="INTERFACE[:CHANNEL][,KEY=VALUE...], or give the bus with the options below "
        f"(default: python-can's environment and config file, else {DEFAULT_NODE_BUS})",
    )
    add_bus_arguments(parser.add_argument_group("bus (python-can's options, instead of --bus)"))
    parser.add_argument(
        "--dbc",
        type=Path,
        default=pump_dbc.DBC_PATH,
        metavar="FILE",
        help="DBC file (default: the bench's pump.dbc)",
    )
    parser.add_argument(
        "--duration",
        type=positive_seconds,
        default=None,
        metavar="SECONDS",
        help="stop after this much node time (default: until SIGINT/SIGTERM)",
    )
    parser.add_argument(
        "--supervised",
        action="store_true",
        help="stop when the parent process dies (SIGTERM from the kernel on Linux) or "
        "closes this process's stdin: how the harness starts its nodes",
    )
    add_arguments(parser)
    return parser


def node_main(
    prog: str,
    description: str,
    add_arguments: Callable[[argparse.ArgumentParser], None],
    build: Callable[[argparse.Namespace, Any], Node],
    argv: Sequence[str] | None = None,
) -> int:
    """Parse ``argv``, build the node, run it on the bus in real time; the exit status."""
    parser = node_parser(prog, description, add_arguments)
    args = parser.parse_args(argv)
    try:
        choice = bus_from_args(args, args.bus, default=DEFAULT_NODE_BUS, use_config=True)
        runtime = runtime_settings(args)
    except ValueError as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    assert choice is not None  # there is a default
    if choice.note is not None:
        print(f"{prog}: {choice.note}", file=sys.stderr)
    args.bus = str(choice.spec)
    args.bus_spec = choice.spec
    single_threaded_blas()  # OpenBLAS's spinning threads would compete with the deadlines
    stopping = threading.Event()  # set by SIGINT/SIGTERM, from now on: a clean stop

    def stop(signum: int, frame: Any) -> None:
        stopping.set()

    previous = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    if args.supervised:
        supervise(stopping)
    try:
        return _run(prog, parser, args, build, stopping, runtime)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


PR_SET_PDEATHSIG = 1  #: linux/prctl.h


def parent_death_signal(signum: int) -> bool:
    """Ask the kernel to send ``signum`` to this process when its parent dies (Linux's
    ``prctl(PR_SET_PDEATHSIG)``); whether that was possible here."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or None, use_errno=True)
        return int(libc.prctl(PR_SET_PDEATHSIG, signum, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


def supervise(stopping: threading.Event) -> None:
    """Stop (set ``stopping``) when the parent dies: the kernel's SIGTERM where there is
    one (the SIGTERM handler sets ``stopping``), and EOF on stdin everywhere (a thread
    blocked reading it: no clock, no polling). A parent that died before this ran has
    closed the pipe already, so the EOF comes at once."""
    parent_death_signal(signal.SIGTERM)

    def watch_stdin() -> None:
        try:
            while os.read(sys.stdin.fileno(), 4096):
                pass  # the harness writes nothing; anything written is ignored
        except (OSError, ValueError):
            pass  # no stdin at all: nothing to watch, as if it were closed
        stopping.set()

    threading.Thread(target=watch_stdin, name="parent-watch", daemon=True).start()


def _run(
    prog: str,
    parser: argparse.ArgumentParser,
    args: argparse.Namespace,
    build: Callable[[argparse.Namespace, Any], Node],
    stopping: threading.Event,
    runtime: RuntimeConfig,
) -> int:
    try:
        db = pump_dbc.load(args.dbc)
    except pump_dbc.ContractError as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    try:
        node = build(args, db)
    except (ValueError, KeyError) as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    note = listener_note(args.bus_spec)
    if note is not None:
        print(f"{prog}: {note}", file=sys.stderr)
    from can import CanInitializationError

    try:
        bus = open_bus(args.bus_spec)
    except CanInitializationError as err:
        parser.exit(2, f"{prog}: error: {err}\n")
    runner = RealTimeRunner(node, bus, config=runtime)
    runner.stop = stopping

    def started() -> None:  # a line a script can wait for before starting the next node
        line = {"node": node.name, "bus": args.bus, "started_wall_s": runner.wall0_s}
        _say(json.dumps(line))

    runner.on_first_step = started
    try:
        stats = runner.run(until_s=args.duration)
    finally:
        drops = kernel_drops(bus)  # socketcan: frames the kernel dropped in front of us
        bus.shutdown()
    counters = getattr(node, "counters", None)
    summary = {
        "node": node.name,
        "bus": args.bus,
        "timing": stats.to_dict(),
        "kernel_drops": drops,
        "counters": asdict(counters)
        if is_dataclass(counters) and not isinstance(counters, type)
        else None,
    }
    _say(json.dumps(summary))
    return 0


def _say(line: str) -> None:
    """Print ``line`` on stdout; a reader gone (the parent died) is not an error."""
    try:
        print(line, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's exit flush is quiet


# -- settings as options ------------------------------------------------------------------------


_SWITCHLESS = object()  # Flag.const when the option takes a value


@dataclass(frozen=True)
class Flag:
    """A command-line option that sets one or more settings (``nodekit.settings``) by their
    dotted paths. Its type, its help and its default come from the first path's field, so an
    option can never disagree with the model. ``const``: a switch that sets the paths to
    that value (``--no-monitors`` sets ``ecu.monitors.enabled`` to false)."""

    flag: str
    paths: tuple[str, ...]
    metavar: str | None = None
    const: Any = _SWITCHLESS
    help: str | None = None  #: replaces the field's documentation


def _dest(flag: str) -> str:
    return "setting:" + flag.lstrip("-")


def add_setting_flags(parser: Any, root: Any, flags: Sequence[Flag]) -> None:
    """Add ``flags`` to ``parser`` (a parser or an argument group). ``root``: the settings
    object whose values are the defaults the help states. Nothing is defaulted in argparse:
    an option not given leaves the setting alone."""
    for f in flags:
        cls, field = settings.field_at(type(root), f.paths[0])
        doc = f.help or field.metadata.get("doc", "")
        if f.const is not _SWITCHLESS:
            parser.add_argument(
                f.flag,
                dest=_dest(f.flag),
                action="store_const",
                const=f.const,
                default=argparse.SUPPRESS,
                help=doc,
            )
            continue
        hint = typing.get_type_hints(cls)[field.name]
        current = settings.value_at(root, f.paths[0])
        parser.add_argument(
            f.flag,
            dest=_dest(f.flag),
            type=_text_type(hint),
            default=argparse.SUPPRESS,
            metavar=f.metavar,
            help=f"{doc} (default: {shown_value(current)})",
        )


def shown_value(value: Any) -> str:
    """A setting's value as its help states it: ``none``, ``0.01``, ``0,24``, ``error``."""
    if value is None:
        return settings.NONE
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, tuple):
        return ",".join(shown_value(v) for v in value)
    return str(getattr(value, "value", value))


def _text_type(hint: Any) -> Callable[[str], Any]:
    def convert(text: str) -> Any:
        try:
            return settings.parse_text(hint, text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None

    convert.__name__ = settings.describe(hint)  # argparse's "invalid X value" never shows
    return convert


def setting_overrides(
    args: argparse.Namespace, flags: Sequence[Flag]
) -> list[tuple[str, Any, str]]:
    """(path, value, flag) for every flag given, in the order of ``flags``."""
    out = []
    for f in flags:
        dest = _dest(f.flag)
        if hasattr(args, dest):
            value = getattr(args, dest)
            out += [(path, value, f.flag) for path in f.paths]
    return out


def apply_overrides(root: Any, overrides: Sequence[tuple[str, Any, str]]) -> Any:
    """``root`` with each override applied; a wrong value is a ``ValueError`` naming the
    option (``--ecu-period: must be at least 1e-05 s, got 0.0``)."""
    for path, value, flag in overrides:
        try:
            root = settings.with_value(root, path, value)
        except settings.SettingError as err:
            raise ValueError(f"{flag}: {err.reason}") from None
    return root


def setting_assignment(text: str) -> tuple[str, str]:
    """``--set PATH=VALUE``: the pair, the value still text."""
    path, sep, value = text.partition("=")
    if not sep or not path.strip():
        raise argparse.ArgumentTypeError(
            f"expected PATH=VALUE such as ecu.period_s=0.01, got {text!r}"
        )
    return path.strip(), value


def apply_assignments(root: Any, pairs: Sequence[tuple[str, str]]) -> Any:
    """``root`` with each ``--set PATH=VALUE`` applied (the value parsed as the field's
    type); a ``ValueError`` naming ``--set`` and the path."""
    for path, text in pairs:
        try:
            hint = settings.value_hint(type(root), path)
            value = settings.parse_text(hint, text)
        except settings.SettingError as err:
            raise ValueError(f"--set {err}") from None
        except ValueError as err:
            raise ValueError(f"--set {path}: {err}") from None
        try:
            root = settings.with_value(root, path, value)
        except settings.SettingError as err:
            raise ValueError(f"--set {err}") from None
    return root


@dataclass(frozen=True)
class _Runtime:
    """What every node process reads of a scenario file besides its own sections."""

    runtime: RuntimeConfig = settings.setting(doc="the real-time runner", factory=RuntimeConfig)

    def __post_init__(self) -> None:
        settings.validate(self)


def runtime_settings(args: argparse.Namespace) -> RuntimeConfig:
    """The ``[runtime]`` section of ``--scenario`` with the ``--set runtime.*`` given, which
    it takes out of ``args.assignments`` (the node's own settings take the rest); a
    ``ValueError`` naming the file and line, or ``--set`` and the path."""
    given = getattr(args, "assignments", None) or []
    mine = [(p, v) for p, v in given if p.partition(".")[0] == "runtime"]
    args.assignments = [a for a in given if a not in mine]
    view = argparse.Namespace(scenario=getattr(args, "scenario", None), assignments=mine)
    return node_settings(view, _Runtime(), ()).runtime


def add_node_settings(
    parser: argparse.ArgumentParser, root: Any, flags: Sequence[Flag], title: str
) -> None:
    """A node process's settings options: ``--scenario FILE`` (the node's sections of a
    scenario file), ``--set PATH=VALUE`` and ``flags`` (views of ``root``'s fields)."""
    g = parser.add_argument_group(title)
    add_file_options(
        g,
        scenario_help="a scenario file (TOML): this node takes its own sections of it "
        f"({', '.join(f.name for f in dataclasses.fields(root))}) and [runtime], the "
        "others are the harness's; the options below override it",
        set_help="set any of this node's settings (or runtime.spin_s) by its path (repeatable)",
    )
    add_setting_flags(g, root, flags)


def add_file_options(group: Any, *, scenario_help: str, set_help: str) -> None:
    """``--scenario FILE`` and ``--set PATH=VALUE`` (repeatable), the two ways to give a
    setting that every command and node process shares."""
    group.add_argument("--scenario", type=Path, default=None, metavar="FILE", help=scenario_help)
    group.add_argument(
        "--set",
        dest="assignments",
        type=setting_assignment,
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help=set_help,
    )


def node_settings(
    args: argparse.Namespace,
    root: Any,
    flags: Sequence[Flag],
    *,
    borrowed: Mapping[str, Sequence[str]] | None = None,
) -> Any:
    """``root`` with the node's sections of ``--scenario``, then ``--set``, then ``flags``
    applied; a ``ValueError`` naming the file, the line and the path, or the option.
    ``borrowed``: sections of another node of which this one reads only these keys (the
    plant reads the ECU's ``period_s``)."""
    if args.scenario is not None:
        data, text = settings.read_toml(args.scenario)
        mine = {f.name for f in dataclasses.fields(root)}
        taken = {k: v for k, v in data.items() if k in mine}
        for section, keys in (borrowed or {}).items():
            if isinstance(taken.get(section), Mapping):
                taken[section] = {k: v for k, v in taken[section].items() if k in keys}
        try:
            root = settings.from_mapping(type(root), taken, base=root)
        except settings.SettingError as err:
            line = settings.locate(text, err.path)
            raise ValueError(f"{args.scenario}{':' + str(line) if line else ''}: {err}") from None
    root = apply_assignments(root, args.assignments)
    return apply_overrides(root, setting_overrides(args, flags))
