"""python-can's bus options, beside the bench's ``--bus SPEC``, for every command that opens
a bus: ``-i/--interface``, ``-c/--channel``, ``-b/--bitrate``, ``--bus-kwargs KEY=VALUE ...``
(as python-can's own tools, ``can.cli.add_bus_arguments``), and python-can's configuration
(``CAN_INTERFACE``/``CAN_CHANNEL``/``CAN_BITRATE``, ``~/.canrc`` and the other files
``can.util.load_config`` reads) for a real-time bus the command line does not name.

They are another spelling of a spec, not another way to open a bus: ``bus_from_args`` turns
them into the ``BusSpec`` that ``parse_bus_spec`` would give, which ``open_bus`` opens.
Precedence, key by key as in python-can: the command line, then the environment, then the
config file, then the command's default bus. ``--bus`` with any of the options is an error.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Any

from .busspec import BusSpec, make_bus_spec, parse_bus_option, parse_bus_spec

__all__ = ["BusChoice", "add_bus_arguments", "bus_flags_given", "bus_from_args"]

_KEYS = ("interface", "channel", "bitrate", "bus_kwargs")


def _flags(prefix: str | None) -> dict[str, tuple[str, ...]]:
    """The option strings of each key: python-can's, or ``--PREFIX-KEY`` for one of
    several buses (``can.cli``'s ``prefix``). A command's main bus (no prefix, or ``bus``:
    ``--bus-interface`` beside ``--bus``) has ``-i``/``-c``/``-b`` too."""
    long = {
        "interface": "--interface",
        "channel": "--channel",
        "bitrate": "--bitrate",
        "bus_kwargs": "--bus-kwargs",
    }
    if prefix:
        long = {k: f"--{prefix}-{v[2:]}" for k, v in long.items()}
        if prefix == "bus":  # --bus-bus-kwargs says nothing --bus-kwargs does not
            long["bus_kwargs"] = "--bus-kwargs"
    main = prefix in (None, "bus")
    shorts = {"interface": "-i", "channel": "-c", "bitrate": "-b"} if main else {}
    return {k: ((shorts[k],) if k in shorts else ()) + (long[k],) for k in _KEYS}


def _dest(prefix: str | None, key: str) -> str:
    return f"busarg:{prefix or ''}:{key}"


def _bitrate(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a bitrate in bit/s, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be a bitrate > 0 bit/s, got {text!r}")
    return value


def _kwarg(text: str) -> tuple[str, Any]:
    try:
        key, value = parse_bus_option(text)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    if key in ("interface", "channel"):
        raise argparse.ArgumentTypeError(f"give the {key} with its own option, not as {text!r}")
    return key, value


def _interface(name: str) -> str:
    """``--interface``'s check: one of python-can's interfaces, its plugins included
    (``can.VALID_INTERFACES``), in argparse's words for a choice. A check at parse time, not
    argparse's ``choices``, which its help lists and so would import python-can (and read
    its plugins' entry points) for every ``--help``."""
    import can

    if name not in can.VALID_INTERFACES:
        known = ", ".join(map(repr, sorted(can.VALID_INTERFACES)))
        raise argparse.ArgumentTypeError(f"invalid choice: {name!r} (choose from {known})")
    return name


def add_bus_arguments(group: Any, *, prefix: str | None = None, what: str = "the bus") -> None:
    """Add the options of one bus to ``group`` (a parser or an argument group). ``prefix``:
    ``--PREFIX-interface`` and so on, for a command with several buses."""
    flags = _flags(prefix)
    group.add_argument(
        *flags["interface"],
        dest=_dest(prefix, "interface"),
        type=_interface,
        default=None,
        metavar="NAME",
        help=f"python-can interface of {what} (socketcan, virtual, pcan, ...)",
    )
    group.add_argument(
        *flags["channel"],
        dest=_dest(prefix, "channel"),
        default=None,
        metavar="CHANNEL",
        help=f"python-can channel of {what} (vcan0, can0, PCAN_USBBUS1, ...)",
    )
    group.add_argument(
        *flags["bitrate"],
        dest=_dest(prefix, "bitrate"),
        type=_bitrate,
        default=None,
        metavar="BIT/S",
        help=f"the controller's bitrate of {what}, for interfaces that set it (not socketcan)",
    )
    group.add_argument(
        *flags["bus_kwargs"],
        dest=_dest(prefix, "bus_kwargs"),
        type=_kwarg,
        nargs="+",
        default=None,
        metavar="KEY=VALUE",
        help=f"more keyword arguments of can.Bus for {what}, e.g. fd=true",
    )


def bus_flags_given(args: argparse.Namespace, prefix: str | None = None) -> list[str]:
    """The options of ``add_bus_arguments`` given on the command line, as a user spells them."""
    flags = _flags(prefix)
    return ["/".join(flags[k]) for k in _KEYS if getattr(args, _dest(prefix, k), None) is not None]


@dataclass(frozen=True)
class BusChoice:
    """The bus a command opens and where it came from: ``note`` is one line to say on
    stderr when python-can's environment or config file chose part of it, else None."""

    spec: BusSpec
    note: str | None = None


def bus_from_args(
    args: argparse.Namespace,
    spec_text: str | None,
    *,
    prefix: str | None = None,
    spec_option: str = "--bus",
    default: str | None,
    use_config: bool,
) -> BusChoice | None:
    """The bus ``spec_text`` (``--bus``) or the options of ``add_bus_arguments`` name.

    Neither given: with ``use_config`` python-can's environment and config file fill what
    the options leave out (``can.util.load_config``), then ``default`` (a spec) does; None
    when there is no ``default`` and nothing names a bus. ``ValueError``, one line naming
    the option or the source, for ``--bus`` with the options or anything they cannot open.
    """
    given = {k: getattr(args, _dest(prefix, k), None) for k in _KEYS}
    named = bus_flags_given(args, prefix)
    if spec_text is not None:
        if named:
            raise ValueError(
                f"{spec_option} and {named[0]}: name the bus once, as {spec_option} SPEC or "
                f"as {'/'.join(named)}"
            )
        try:
            return BusChoice(parse_bus_spec(spec_text))
        except ValueError as err:
            raise ValueError(f"{spec_option}: {err}") from None
    options: dict[str, Any] = dict(given["bus_kwargs"] or ())
    if given["bitrate"] is not None:
        options["bitrate"] = given["bitrate"]
    wanted: dict[str, Any] = {k: given[k] for k in ("interface", "channel") if given[k] is not None}
    sources = dict.fromkeys(wanted, "the command line")
    if use_config:
        config, sources = _configured(wanted)
        wanted = config
    if "interface" not in wanted:
        if default is None:
            if not named:
                return None
            flag = "/".join(_flags(prefix)["interface"])
            raise ValueError(f"{'/'.join(named)}: give the bus's interface too ({flag})")
        base = parse_bus_spec(default)
        wanted["interface"] = base.interface
        if "channel" not in wanted and base.channel is not None:
            wanted["channel"] = base.channel
        options = {**base.options, **options}
    what = " ".join(named) if named else "python-can's configuration"
    spec = make_bus_spec(wanted["interface"], wanted.get("channel"), options, what=what)
    told = sorted({s for s in sources.values() if s != "the command line"})
    if not told:
        return BusChoice(spec)
    by_source: dict[str, list[str]] = {}
    for key, src in sources.items():
        by_source.setdefault(src, []).append(key)
    parts = ", ".join(f"{' and '.join(keys)} from {src}" for src, keys in by_source.items())
    return BusChoice(spec, f"bus {spec} ({parts})")


_ENV = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL"}


def _configured(wanted: dict[str, Any]) -> tuple[dict[str, Any], dict[str, str]]:
    """``wanted`` with the interface and channel python-can's environment and config file
    give for what it leaves out, and where each came from."""
    import can.util

    try:
        config: dict[str, Any] = dict(can.util.load_config(config=dict(wanted)))
    except can.CanInterfaceNotImplementedError as err:
        env = can.util.load_environment_config()
        if "interface" in env:
            raise ValueError(f"environment {_ENV['interface']}: {err}") from None
        found = can.util.load_file_config()
        if found.get("interface") or found.get("bustype"):
            files = ", ".join(can.util.CONFIG_FILES)
            raise ValueError(f"python-can's config file ({files}): {err}") from None
        # no interface anywhere: the default's, with a configured channel if there is
        # one (any interface python-can knows does to ask for the channel alone)
        probe = can.util.load_config(config={**wanted, "interface": "virtual"})
        config = {k: v for k, v in probe.items() if k != "interface"}
    except (ValueError, TypeError) as err:
        raise ValueError(f"python-can's configuration: {err}") from None
    env = can.util.load_environment_config()
    out: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for key in ("interface", "channel"):
        value = config.get(key)
        if value is None:
            continue
        out[key] = value if key == "interface" else str(value)
        if key in wanted:
            sources[key] = "the command line"
        elif key in env:
            sources[key] = f"the environment ({_ENV[key]})"
        else:
            sources[key] = "python-can's config file"
    return out, sources
