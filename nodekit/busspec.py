"""One grammar for naming a bus, everywhere: ``INTERFACE[:CHANNEL][,KEY=VALUE...]``.

Examples::

    virtual                      python-can's in-process virtual bus, channel "vcan0"
    virtual:bench1               ... on channel "bench1"
    socketcan:vcan0              Linux SocketCAN (vcan or a real controller)
    remote:ws://127.0.0.1:54701  python-can-remote's shared bus over a websocket
    pcan:PCAN_USBBUS1,bitrate=500000
    kvaser:0,bitrate=500000,fd=true

The interface is any python-can knows, its plugins included (``can.interfaces``); the
channel is everything after the first ``:`` up to the first ``,``; options are keyword
arguments of ``can.Bus``, their values read with python-can's own ``cast_from_string``
(numbers, ``true``/``false``, else text). Bad text raises ``ValueError`` naming the spec; a
bus that cannot be opened raises ``can.CanInitializationError`` naming the interface and why.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from .kerneldrops import set_receive_buffer

if TYPE_CHECKING:
    import can

# python-can is imported by the functions that use it: a parser whose ``--bus`` takes
# ``parse_bus_spec`` is built (and its ``--help`` printed) without it.

__all__ = [
    "BusSpec",
    "listener_note",
    "make_bus_spec",
    "open_bus",
    "parse_bus_option",
    "parse_bus_spec",
]

#: Interfaces that come from a separate package, with its name, for a helpful error.
_PLUGINS = {"remote": "python-can-remote"}
#: Interfaces that need a channel to mean anything.
_NEED_CHANNEL = {"socketcan", "remote", "pcan", "kvaser", "vector", "slcan", "serial"}
_DEFAULT_CHANNEL = {"virtual": "vcan0", "hilbench": "vcan0"}
_OPTION = re.compile(r"^(?P<key>[A-Za-z_][A-Za-z0-9_-]*)=(?P<value>.*)$")


@dataclass(frozen=True)
class BusSpec:
    """A parsed bus spec: what ``can.Bus`` is called with."""

    interface: str
    channel: str | None
    options: dict[str, Any] = field(default_factory=dict)

    def kwargs(self) -> dict[str, Any]:
        """Keyword arguments for ``can.Bus``."""
        kw: dict[str, Any] = {"interface": self.interface, **self.options}
        if self.channel is not None:
            kw["channel"] = self.channel
        return kw

    def __str__(self) -> str:
        text = self.interface if self.channel is None else f"{self.interface}:{self.channel}"
        return ",".join([text, *(f"{k}={v}" for k, v in self.options.items())])


def parse_bus_spec(text: str) -> BusSpec:
    """``"socketcan:vcan0"`` -> ``BusSpec("socketcan", "vcan0", {})``; ``ValueError`` if bad."""
    if not isinstance(text, str) or not text.strip():
        raise ValueError("bus spec is empty: give INTERFACE[:CHANNEL], e.g. socketcan:vcan0")
    head, *opts = text.strip().split(",")
    interface, sep, channel = head.partition(":")
    options: dict[str, Any] = {}
    for opt in opts:
        try:
            key, value = parse_bus_option(opt)
        except ValueError as err:
            raise ValueError(f"bus spec {text!r}: {err}") from None
        if key in ("interface", "channel"):
            raise ValueError(f"bus spec {text!r}: give the {key} before the first ','")
        options[key] = value
    return make_bus_spec(
        interface.strip(), channel.strip() if sep else None, options, what=f"bus spec {text!r}"
    )


def parse_bus_option(text: str) -> tuple[str, Any]:
    """``KEY=VALUE``, one keyword argument of ``can.Bus``: the key (``-`` read as ``_``) and
    the value read with python-can's ``cast_from_string``; ``ValueError`` if not KEY=VALUE."""
    m = _OPTION.match(text.strip())
    if not m:
        raise ValueError(f"option {text!r} is not KEY=VALUE")
    from can.util import cast_from_string

    return m["key"].replace("-", "_"), cast_from_string(m["value"])


def make_bus_spec(
    interface: str, channel: str | None, options: dict[str, Any], *, what: str
) -> BusSpec:
    """The spec of these parts, checked as a spec string's are (the interface python-can
    knows, a channel where one is needed, the interface's default channel where there is
    one); ``what`` names them in the ``ValueError``."""
    import can

    if interface not in can.interfaces.VALID_INTERFACES:
        hint = f" (install {_PLUGINS[interface]})" if interface in _PLUGINS else ""
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise ValueError(f"{what}: unknown interface {interface!r}{hint}; python-can knows {known}")
    chan = channel or _DEFAULT_CHANNEL.get(interface)
    if chan is None and interface in _NEED_CHANNEL:
        raise ValueError(f"{what}: {interface} needs a channel, e.g. {interface}:NAME")
    return BusSpec(interface, chan, dict(options))


#: Interfaces whose bus listens beyond this machine: python-can's ``udp_multicast`` binds
#: its port (default 43113) on every network interface (``sock.bind(("", port))``), so any
#: host on the network can put frames on it. (``remote`` and ``socketcand`` connect to a
#: server; they listen on nothing.)
_LISTENS_BEYOND_LOOPBACK = ("udp_multicast",)


def listener_note(spec: BusSpec | str) -> str | None:
    """One line to say on stderr before opening a bus that listens beyond loopback; None
    for every other bus. Said, not refused: such a bus is a user's choice to share one."""
    if isinstance(spec, str):
        spec = parse_bus_spec(spec)
    if spec.interface not in _LISTENS_BEYOND_LOOPBACK:
        return None
    port = spec.options.get("port", 43113)
    return (
        f"note: bus {spec} listens on every network interface (UDP port {port} on 0.0.0.0 "
        "and ::): any host on the network can put frames on it (socketcan:vcan0 or "
        "remote:ws://127.0.0.1:PORT stay on this machine)"
    )


def open_bus(spec: BusSpec | str, **overrides: Any) -> can.BusABC:
    """Open the bus a spec names; ``overrides`` win over the spec's options.

    One option is the bench's own, not python-can's: ``rcvbuf=BYTES`` (socketcan only)
    asks for that receive buffer on the bus's socket (``SO_RCVBUF``): how many frames the
    kernel queues for a reader that falls behind before it drops them (see
    ``nodekit.kerneldrops``)."""
    import can

    if isinstance(spec, str):
        spec = parse_bus_spec(spec)
    kwargs = spec.kwargs() | overrides
    rcvbuf = kwargs.pop("rcvbuf", None)
    if rcvbuf is not None:
        if spec.interface != "socketcan":
            raise can.CanInitializationError(
                f"cannot open bus {spec}: rcvbuf applies to socketcan buses only"
            )
        if not (isinstance(rcvbuf, int) and not isinstance(rcvbuf, bool) and rcvbuf > 0):
            raise can.CanInitializationError(
                f"cannot open bus {spec}: rcvbuf must be a whole number of bytes > 0, "
                f"got {rcvbuf!r}"
            )
    try:
        bus = can.Bus(**kwargs)
    except Exception as err:  # each backend fails in its own way; say which and why
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise can.CanInitializationError(f"cannot open bus {spec}: {reason}") from err
    if rcvbuf is not None:
        try:
            set_receive_buffer(bus, rcvbuf)
        except (OSError, ValueError) as err:
            bus.shutdown()
            raise can.CanInitializationError(f"cannot open bus {spec}: rcvbuf: {err}") from err
    return bus
