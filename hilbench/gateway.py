"""The wire as a gateway node in real time: two python-can buses, one ``Wire`` model between.

In virtual time ``hilbench.wire.Wire`` decides when every frame is delivered. In real time
the same object runs here, unchanged, between two buses: a frame received on side A is
submitted to the wire at its receive instant, and sent on side B when the wire says its
transmission ends (and B to A the same way, through the same wire, so frames of both sides
compete for one modelled bus, as they do in virtual time).

How it keeps time: one thread per side blocks in ``bus.recv`` and submits what arrives;
the scheduler thread waits, on a condition variable, for the wire's next event, an
absolute instant on ``time.monotonic_ns`` (the remaining time is recomputed from that
instant on every wake, as ``nodekit.RealTimeRunner`` does, so nothing drifts), then
advances the wire to the instant it woke and sends what was delivered. The receive
instant is the frame's own timestamp (the sender's send on python-can's ``virtual`` bus,
the kernel's receive stamp on socketcan) moved onto the monotonic clock, never later than
when the gateway took it nor earlier than the wire's last advance (the model stays causal).

What a frame must not do:

- go back to the side it came from: each frame is tagged with its side on submission (the
  wire keeps ``channel``) and sent on the other side only;
- come back as an echo of the gateway's own send and be forwarded again: the buses are
  opened with ``receive_own_messages=False`` where the interface takes it (``virtual``,
  ``socketcan``, ``remote``, unless the spec says otherwise), frames marked ``is_rx=False``
  on ``virtual`` (its own echoes) are dropped, and a frame equal to one the gateway sent on
  that side in the last ``ECHO_WINDOW_S`` is taken for its echo (``remote`` does not carry
  ``is_rx``). Those are counted (``echoes_dropped``). On ``socketcan`` python-can's
  ``is_rx`` is False for every frame sent on this host (the kernel's ``MSG_DONTROUTE``:
  locally generated, whichever process sent it), so there it says nothing about echoes and
  is not looked at: with ``receive_own_messages=False`` the kernel loops none back.

Stats (fixed memory: ``nodekit.Histogram``): per direction the frames received, forwarded
and lost (the wire's seeded loss), the measured added delay (send instant on the far side
minus receive instant), the delay the model intended (end of transmission minus receive
instant) and their difference, the gateway's lateness behind the model: how far this
host's scheduling is from the model. Bus load is the wire's busy time over the run.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from copy import copy
from dataclasses import dataclass, field
from typing import Any

import can
from can.interfaces.virtual import VirtualBus

from nodekit import BusSpec, Histogram, kernel_drops, parse_bus_spec

from .errors import ConfigError
from .faults import GatewayFaults
from .wire import Wire, WireConfig

__all__ = [
    "ECHO_WINDOW_S",
    "DirectionStats",
    "Gateway",
    "GatewayStats",
    "delay_text",
    "gateway_specs",
    "merged",
    "open_gateway_bus",
    "summary_lines",
]

#: A frame equal to one the gateway sent on a side this recently is taken for its echo.
ECHO_WINDOW_S = 0.5
#: Interfaces whose ``can.Bus`` takes ``receive_own_messages`` (remote passes it on to the
#: bus its server opens for us).
_OWN_MESSAGES_KW = ("virtual", "socketcan", "remote")
#: How often the receive threads look at the stop flag.
_POLL_S = 0.05
#: A frame stamp further than this behind the instant it was taken is not trusted.
_STAMP_TRUST_NS = 100_000_000


def open_gateway_bus(spec: BusSpec) -> can.BusABC:
    """Open one side's bus: without its own frames where the interface can say so. A bus
    that cannot be opened is a ``hilbench.errors.BusOpenError`` naming it."""
    options = dict(spec.options)
    if spec.interface in _OWN_MESSAGES_KW:
        options.setdefault("receive_own_messages", False)
    if spec.interface == "virtual":  # stamp each frame when sent (python-can's default)
        options.setdefault("preserve_timestamps", False)
    from .scenario import open_bench_bus  # the one place that turns open errors into ours

    return open_bench_bus(BusSpec(spec.interface, spec.channel, options))


def merged(hists: Sequence[Histogram]) -> Histogram:
    """One histogram of several of the same range (the overall figures of both directions)."""
    out = Histogram(hists[0].range_us)
    for h in hists:
        out.merge(h)
    return out


@dataclass
class DirectionStats:
    """One direction through the gateway (frames received on one side, sent on the other)."""

    range_us: int = 100_000
    received: int = 0
    forwarded: int = 0
    lost: int = 0  #: dropped by the wire's seeded loss
    fault_dropped: int = 0  #: dropped by a ``drop`` fault
    send_errors: int = 0
    in_flight_at_stop: int = 0
    #: measured: send instant on the far side minus receive instant
    added_delay: Histogram = field(init=False, repr=False)
    #: the model's: end of transmission minus receive instant
    model_delay: Histogram = field(init=False, repr=False)
    #: measured minus the model's: the host's scheduling
    lateness: Histogram = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.added_delay = Histogram(self.range_us)
        self.model_delay = Histogram(self.range_us)
        self.lateness = Histogram(self.range_us)

    def to_dict(self) -> dict[str, Any]:
        return {
            "received": self.received,
            "forwarded": self.forwarded,
            "lost": self.lost,
            "fault_dropped": self.fault_dropped,
            "send_errors": self.send_errors,
            "in_flight_at_stop": self.in_flight_at_stop,
            "added_delay_us": self.added_delay.summary(),
            "model_delay_us": self.model_delay.summary(),
            "lateness_us": self.lateness.summary(),
        }


@dataclass
class GatewayStats:
    """What the gateway did; ``to_dict`` has the virtual-time ``wire`` dict's keys and more."""

    names: tuple[str, str]
    directions: dict[str, DirectionStats]
    echoes_dropped: int = 0
    receive_errors: int = 0
    elapsed_s: float = 0.0
    #: per side: frames the kernel dropped in front of the gateway (socketcan only)
    kernel_drops: dict[str, int] = field(default_factory=dict)

    def direction(self, side: int) -> DirectionStats:
        """The direction of frames received on ``side`` (0: A, 1: B)."""
        a, b = self.names
        return self.directions[f"{a}->{b}" if side == 0 else f"{b}->{a}"]

    def overall(self, what: str) -> Histogram:
        """``added_delay``, ``model_delay`` or ``lateness`` of both directions together."""
        return merged([getattr(d, what) for d in self.directions.values()])

    def to_dict(self, wire: Wire) -> dict[str, Any]:
        return {
            **wire.stats.to_dict(self.elapsed_s),
            "gateway": True,
            "sides": list(self.names),
            "elapsed_s": self.elapsed_s,
            "echoes_dropped": self.echoes_dropped,
            "receive_errors": self.receive_errors,
            "kernel_drops": dict(self.kernel_drops),
            "added_delay_us": self.overall("added_delay").summary(),
            "model_delay_us": self.overall("model_delay").summary(),
            "lateness_us": self.overall("lateness").summary(),
            "directions": {k: d.to_dict() for k, d in self.directions.items()},
        }


_Key = tuple[int, bool, bytes]


class Gateway:
    """Forward frames between ``bus_a`` and ``bus_b`` through one ``Wire``; ``run`` until
    ``stop`` is set. The buses are the caller's (opened and shut down by it)."""

    def __init__(
        self,
        bus_a: can.BusABC,
        bus_b: can.BusABC,
        config: WireConfig | None = None,
        *,
        names: tuple[str, str] = ("A", "B"),
        clock_ns: Callable[[], int] = time.monotonic_ns,
        wall_s: Callable[[], float] = time.time,
        faults: GatewayFaults | None = None,
    ) -> None:
        """``config``: the wire; ``None``: frames take no time (a plain forwarder).
        ``faults``: applied to each frame at its receive instant on the gateway's clock,
        before it enters the wire (a delayed frame enters it that much later)."""
        if names[0] == names[1]:
            raise ValueError(f"the two sides need different names, got {names!r}")
        self.config = config if config is not None else WireConfig(bitrate=None)
        self.wire = Wire(self.config)
        self.faults = faults
        self.buses = (bus_a, bus_b)
        #: per side: whether ``is_rx=False`` marks the bus's own frames (python-can's virtual
        #: bus; on socketcan it marks every frame sent on this host, see above)
        self._is_rx_own = tuple(isinstance(b, VirtualBus) for b in self.buses)
        self._clock_ns = clock_ns
        self._wall_s = wall_s
        # Histograms wide enough for the model's own delay plus 100 ms of host lateness.
        range_us = 100_000 + math.ceil((self.config.latency_s + self.config.jitter_s) * 1e6)
        a, b = names
        self.stats = GatewayStats(
            names, {f"{a}->{b}": DirectionStats(range_us), f"{b}->{a}": DirectionStats(range_us)}
        )
        self.stop = threading.Event()
        self._cond = threading.Condition()
        self._t0 = 0  # monotonic ns of the gateway's time 0 (wire times are relative to it)
        self._wall0 = 0.0  # wall-clock s at the same instant
        self._advanced_ns = 0  # the wire's last advance (gateway time)
        self._next_tag = 0
        self._in_flight: dict[int, tuple[int, int, can.Message]] = {}  # tag -> side, rx, msg
        self._sent: tuple[dict[_Key, deque[int]], dict[_Key, deque[int]]] = ({}, {})
        self._echo_ns = round(ECHO_WINDOW_S * 1e9)
        self.started = threading.Event()  #: set once both receivers listen

    def _now(self) -> int:
        return self._clock_ns() - self._t0

    @property
    def wall0_s(self) -> float | None:
        """The wall-clock instant of the gateway's time 0 (``None`` before ``run``)."""
        return self._wall0 if self.started.is_set() else None

    def run(self, until_s: float | None = None) -> GatewayStats:
        """Forward until ``stop`` is set (or ``until_s`` seconds have passed); the stats."""
        self._t0 = self._clock_ns()
        self._wall0 = self._wall_s()
        receivers = [
            threading.Thread(
                target=self._receive,
                args=(side,),
                daemon=True,
                name=f"gateway-rx-{self.stats.names[side]}",
            )
            for side in (0, 1)
        ]
        for thread in receivers:
            thread.start()
        self.started.set()
        end_ns = None if until_s is None else round(until_s * 1e9)
        try:
            self._schedule(end_ns)
        finally:
            self.stop.set()
            with self._cond:
                self._cond.notify_all()
            for thread in receivers:
                thread.join(timeout=5)
            self.stats.elapsed_s = self._now() * 1e-9
            for name, bus in zip(self.stats.names, self.buses):
                drops = kernel_drops(bus)
                if drops is not None:
                    self.stats.kernel_drops[name] = drops
            for side, _, _ in self._in_flight.values():
                self.stats.direction(side).in_flight_at_stop += 1
        return self.stats

    # -- the scheduler: the wire's next event, an absolute deadline -------------------------

    def _schedule(self, end_ns: int | None) -> None:
        cond, wire = self._cond, self.wire
        while not self.stop.is_set():
            with cond:
                now = self._now()
                if end_ns is not None and now >= end_ns:
                    break
                event = wire.next_event_ns()
                if event is None or event > now:
                    wake = now + round(_POLL_S * 1e9) if event is None else event
                    if end_ns is not None:
                        wake = min(wake, end_ns)
                    # Woken early by a new frame or by the deadline: look again either way.
                    cond.wait(max(wake - now, 0) * 1e-9)
                    continue
                self._advanced_ns = now
                delivered = wire.advance(now)
                jobs = []
                for msg in delivered:
                    side, rx_ns, original = self._in_flight.pop(msg.channel)  # type: ignore[arg-type]
                    jobs.append((side, rx_ns, round(msg.timestamp * 1e9), original))
                    self._remember_sent(1 - side, original, now)
            for side, rx_ns, end_ns_model, original in jobs:
                self._send(side, rx_ns, end_ns_model, original)

    def _send(self, side: int, rx_ns: int, end_ns: int, original: can.Message) -> None:
        out = copy(original)
        out.channel = None
        out.is_rx = True
        out.timestamp = self._wall_s()  # buses that keep the stamp get a wall-clock one
        d = self.stats.direction(side)
        try:
            self.buses[1 - side].send(out)
        except can.CanError:
            d.send_errors += 1
            return
        sent_ns = self._now()
        d.forwarded += 1
        d.added_delay.add_ns(sent_ns - rx_ns)
        d.model_delay.add_ns(end_ns - rx_ns)
        d.lateness.add_ns(sent_ns - end_ns)

    # -- own frames: what an echo looks like ------------------------------------------------

    @staticmethod
    def _key(msg: can.Message) -> _Key:
        return (msg.arbitration_id, msg.is_extended_id, bytes(msg.data))

    def _remember_sent(self, side: int, msg: can.Message, now: int) -> None:
        sent = self._sent[side]
        queue = sent.setdefault(self._key(msg), deque())
        while queue and now - queue[0] > self._echo_ns:  # a frame repeated on a quiet bus
            queue.popleft()
        queue.append(now)
        if len(sent) > 4096:  # a bus that never echoes: forget what is too old to be one
            for key in [k for k, q in sent.items() if now - q[-1] > self._echo_ns]:
                del sent[key]

    def _is_echo(self, side: int, msg: can.Message, now: int) -> bool:
        if msg.is_rx is False and self._is_rx_own[side]:  # virtual marks the bus's own frames
            return True
        queue = self._sent[side].get(self._key(msg))
        while queue and now - queue[0] > self._echo_ns:
            queue.popleft()
        if queue:
            queue.popleft()
            return True
        return False

    # -- the receivers ----------------------------------------------------------------------

    def _rx_instant(self, msg: can.Message, taken_ns: int) -> int:
        """The frame's stamp on the gateway's clock, within [last advance, taken]."""
        stamp = round((msg.timestamp - self._wall0) * 1e9)
        if not taken_ns - _STAMP_TRUST_NS <= stamp <= taken_ns:
            stamp = taken_ns
        return max(stamp, self._advanced_ns)

    def _receive(self, side: int) -> None:
        bus, cond, wire = self.buses[side], self._cond, self.wire
        d = self.stats.direction(side)
        while not self.stop.is_set():
            batch: list[can.Message] = []
            try:
                msg = bus.recv(timeout=_POLL_S)
                while msg is not None:  # all that is there, submitted under one lock
                    batch.append(msg)
                    msg = bus.recv(timeout=0.0)
            except (can.CanError, OSError):
                self.stats.receive_errors += 1
                if self.stop.wait(_POLL_S):
                    break
            if not batch:
                continue
            taken = self._now()
            with cond:
                for msg in batch:
                    if msg.is_error_frame:
                        continue
                    if self._is_echo(side, msg, taken):
                        self.stats.echoes_dropped += 1
                        continue
                    d.received += 1
                    rx_ns = self._rx_instant(msg, taken)
                    at_ns = rx_ns
                    if self.faults is not None:
                        faulted, at_ns = self.faults.apply(rx_ns, msg)
                        if faulted is None:
                            d.fault_dropped += 1
                            continue
                        msg = faulted
                    self._next_tag += 1
                    tagged = copy(msg)
                    tagged.channel = self._next_tag
                    lost = wire.stats.lost
                    wire.submit(tagged, at_ns)
                    if wire.stats.lost != lost:
                        d.lost += 1
                    else:
                        self._in_flight[self._next_tag] = (side, rx_ns, msg)
                cond.notify()


def gateway_specs(side_a: str, side_b: str, *, options: tuple[str, str]) -> tuple[BusSpec, BusSpec]:
    """Parse and check the two sides' specs; ``options`` name them in the errors."""
    specs = []
    for text, option in zip((side_a, side_b), options):
        try:
            spec = parse_bus_spec(text)
        except ValueError as err:
            raise ConfigError(f"{option}: {err}") from err
        if spec.interface == "hilbench":
            raise ConfigError(
                f"{option}: bus hilbench is the virtual-time bus: a gateway runs in real time"
            )
        specs.append(spec)
    a, b = specs
    if (a.interface, a.channel) == (b.interface, b.channel):
        raise ConfigError(
            f"{options[0]} and {options[1]} name the same bus ({a}): a gateway "
            "joins two different buses"
        )
    return a, b


def summary_lines(stats: GatewayStats, wire: Wire) -> list[str]:
    """The gateway's summary, for people (the JSON has it all)."""
    c = wire.config
    rate = f"{c.bitrate / 1000:g} kbit/s" if c.bitrate else "no frame time"
    head = (
        f"gateway {stats.names[0]} <-> {stats.names[1]}: {rate}, latency "
        f"{c.latency_s * 1e3:g} ms, jitter {c.jitter_s * 1e3:g} ms, loss {c.loss:g} "
        f"(seed {c.seed}); {stats.elapsed_s:.1f} s, bus load "
        f"{100 * wire.stats.load(stats.elapsed_s):.1f} %, longest wait for the bus "
        f"{wire.stats.max_wait_ns / 1000:.0f} us"
    )
    lines = [head]
    for name, d in stats.directions.items():
        lines.append(
            f"  {name}: received {d.received}, forwarded {d.forwarded}, lost {d.lost}"
            + (f", dropped by faults {d.fault_dropped}" if d.fault_dropped else "")
            + (f", send errors {d.send_errors}" if d.send_errors else "")
        )
    lines.append("  added delay " + delay_text(stats))
    if any(stats.kernel_drops.values()):
        lines.append(
            "  frames the kernel dropped in front of the gateway: "
            + ", ".join(f"{k} {v}" for k, v in stats.kernel_drops.items())
        )
    if stats.echoes_dropped:
        lines.append(f"  own frames seen again and dropped: {stats.echoes_dropped}")
    return lines


def delay_text(stats: GatewayStats) -> str:
    """``p50/p99/max`` of the measured delay, the model's, and the lateness, in us."""

    def fmt(h: Histogram) -> str:
        s = h.summary()
        if not s["n"]:
            return "-"
        return f"{s['p50']:.0f}/{s['p99']:.0f}/{s['max']:.0f}"

    return (
        f"p50/p99/max {fmt(stats.overall('added_delay'))} us, the model's "
        f"{fmt(stats.overall('model_delay'))} us; lateness behind the model "
        f"{fmt(stats.overall('lateness'))} us"
    )
