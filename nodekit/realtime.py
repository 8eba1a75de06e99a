"""Running a step-function node against a real clock, on any python-can bus.

The same nodes that the virtual-time runtime steps (``next_deadline()``,
``step(now, inbox)``) run here by absolute deadlines on a monotonic clock: the runner
sleeps in ``bus.recv(timeout)`` until the node's next deadline, collecting frames as they
come, then steps the node with the time it actually woke. It never accumulates drift
(deadlines are the node's own, measured from the start; nothing is ``sleep(period)``).

Times given to the node are seconds since its time 0 (the next whole wall-clock second, by
default, so that separately started nodes share one grid), counted on ``time.monotonic_ns``.
Received frames carry python-can's timestamps, which are wall-clock (epoch) seconds on
socketcan, virtual and remote buses alike; the runner maps them onto the node's time base
with the offset between the two clocks taken at the start, and keeps them within the
window since the last step, so a plant still applies each voltage frame at (close to)
when it arrived.

How it waits is ``RuntimeConfig`` (the ``[runtime]`` section of a scenario file, the same
for every node): by default it sleeps in ``recv`` until the deadline; with ``spin_s`` it
sleeps until ``spin_s`` before it and then polls ``recv(timeout=0)`` until the deadline,
trading a core's time for waking closer to it.

``TimingStats`` keeps the lateness of every step (how long after its deadline the node ran)
in a fixed histogram (``nodekit.histogram``: 1 us bins to 1 ms, then bins of at most 0.78 %
of their values up to hours), so a long run uses no more memory than a short one.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from copy import copy
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

from .histogram import Histogram
from .settings import nonnegative, setting, validate

if TYPE_CHECKING:
    import can

__all__ = ["Node", "RealTimeRunner", "RuntimeConfig", "TimingStats", "filter_to_rx_ids"]


@dataclass(frozen=True)
class RuntimeConfig:
    """``[runtime]``: how every node's real-time runner waits for its deadlines."""

    spin_s: float = setting(
        0.0,
        "real time: for this long before each deadline the runner polls the bus "
        "(recv with timeout 0) instead of sleeping in it; 0: sleep to the deadline, s",
        check=nonnegative,
    )

    def __post_init__(self) -> None:
        validate(self)


class Node(Protocol):
    """What a runner steps. A node may also have ``rx_ids`` (the ids it receives, as
    ``(id, extended)`` pairs), which the runner turns into the bus's receive filter."""

    name: str

    def next_deadline(self) -> float: ...

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]: ...


_LATENESS_RANGE_US = 1000  # lateness to 1 us up to 1 ms, to 1/128 of itself beyond


@dataclass
class TimingStats:
    """Lateness of the node's steps behind their deadlines, and the frames it moved."""

    late_steps: int = 0  #: steps that started a whole deadline-gap or more late
    frames_in: int = 0
    frames_out: int = 0
    send_errors: int = 0
    lateness: Histogram = field(default_factory=lambda: Histogram(_LATENESS_RANGE_US), repr=False)

    @property
    def steps(self) -> int:
        return self.lateness.n

    @property
    def max_late_ns(self) -> int:
        return self.lateness.max_ns

    def record(self, late_ns: int) -> None:
        self.lateness.add_ns(late_ns)

    def percentile_us(self, q: float) -> float:
        """The ``q``-th percentile (0-100) of lateness, in us (to 1 us below 1 ms, to 0.78 %
        above)."""
        return self.lateness.percentile_us(q)

    def to_dict(self) -> dict[str, Any]:
        lateness = self.lateness.summary()
        lateness.pop("n")
        return {
            "steps": self.steps,
            "late_steps": self.late_steps,
            "lateness_us": lateness,
            "frames_in": self.frames_in,
            "frames_out": self.frames_out,
            "send_errors": self.send_errors,
        }


#: The bits an acceptance filter compares: a standard id's 11, an extended id's 29.
_ID_MASK = {False: 0x7FF, True: 0x1FFFFFFF}


def filter_to_rx_ids(node: Any, bus: can.BusABC) -> None:
    """Make the ids ``node`` receives (its ``rx_ids``, ``(id, extended)`` pairs, if it has
    any) ``bus``'s receive filter: on socketcan the kernel then drops the rest, as a CAN
    controller's acceptance filters would. An extended id is matched on all 29 bits and as
    extended, a standard one on 11 bits and as standard."""
    rx_ids = getattr(node, "rx_ids", None)
    if rx_ids:
        bus.set_filters(
            [{"can_id": i, "can_mask": _ID_MASK[ext], "extended": ext} for i, ext in sorted(rx_ids)]
        )


class RealTimeRunner:
    """Runs one node on one bus until ``stop`` is set (or ``until_s`` of node time)."""

    def __init__(
        self,
        node: Node,
        bus: can.BusABC,
        *,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        wall_s: Callable[[], float] = time.time,
        align_s: float | None = 1.0,
        config: RuntimeConfig | None = None,
    ) -> None:
        """``align_s``: node time 0 is the next wall-clock multiple of it (a whole second by
        default), so nodes started apart, in threads or processes, share one grid: a
        plant sampling every 10 ms and an ECU running 1 ms later every 10 ms stay 1 ms
        apart. ``None`` starts the clock at once. ``config``: how it waits (default: the
        declared defaults, sleeping to each deadline)."""
        if align_s is not None and not align_s > 0:
            raise ValueError(f"align_s must be positive or None, got {align_s!r}")
        self.align_s = align_s
        self.config = RuntimeConfig() if config is None else config
        self.node = node
        self.bus = bus
        self._clock_ns = clock_ns
        self._wall_s = wall_s
        self.stats = TimingStats()
        self.stop = threading.Event()
        #: Wall-clock time (s) of the node's time 0, once ``run`` has started: how to put
        #: several nodes' times (each starts its own clock) on one axis.
        self.wall0_s: float | None = None
        #: Called once, right after the node's first step (its frames sent): the moment
        #: a node is running, for whoever waits on it (a line on stdout, an event).
        self.on_first_step: Callable[[], None] | None = None

    def run(self, until_s: float | Callable[[], float] | None = None) -> TimingStats:
        """Step the node until ``stop`` is set or its next deadline is past ``until_s`` (node
        time; a callable is asked again before every step, so the end can move)."""
        # Here, not at the top: RuntimeConfig is a settings section, read without python-can.
        from can import CanError

        clock, node, bus, stats = self._clock_ns, self.node, self.bus, self.stats
        spin_ns = round(self.config.spin_s * 1e9)
        filter_to_rx_ids(node, bus)
        end = until_s if callable(until_s) else (lambda: until_s)
        t0 = clock()
        wall0 = self._wall_s()
        if self.align_s is not None:  # start at the next multiple of align_s, wall clock
            start = math.ceil(wall0 / self.align_s) * self.align_s
            t0 += round((start - wall0) * 1e9)
            wall0 = start
        self.wall0_s = wall0  # wall-clock time at node time 0
        last_now = 0.0
        while not self.stop.is_set():
            due_s = node.next_deadline()
            end_s = end()
            if end_s is not None and due_s > end_s:
                break
            due_ns = t0 + round(due_s * 1e9)
            inbox: list[can.Message] = []
            # Wait for the deadline, taking frames as they come (recv's timeout is the sleep;
            # within spin_ns of the deadline, a poll).
            while not self.stop.is_set():
                remaining_ns = due_ns - clock()
                msg = bus.recv(timeout=max(remaining_ns - spin_ns, 0) * 1e-9)
                if msg is None:
                    if remaining_ns <= 0:
                        break
                    continue
                inbox.append(msg)
                if remaining_ns <= 0:
                    break
            if self.stop.is_set():
                break
            while (msg := bus.recv(timeout=0.0)) is not None:  # whatever else has arrived
                inbox.append(msg)
            now_ns = clock()
            now = (now_ns - t0) * 1e-9
            # Wall-clock stamps onto the node's time base, on copies: a bus may hand the
            # same message object to every receiver.
            for i, msg in enumerate(inbox):
                inbox[i] = mapped = copy(msg)
                mapped.timestamp = min(max(msg.timestamp - wall0, last_now), now)
            stats.record(now_ns - due_ns)
            stats.frames_in += len(inbox)
            out = node.step(now, inbox)
            for msg in out:
                try:
                    bus.send(msg)
                    stats.frames_out += 1
                except CanError:
                    stats.send_errors += 1  # a full queue or a bus-off: counted, not fatal
            last_now = now
            if node.next_deadline() <= now:
                stats.late_steps += 1
            if stats.steps == 1 and self.on_first_step is not None:
                self.on_first_step()
        return stats
