"""The wire: how long a CAN frame takes, who wins arbitration, and what the bus adds.

In virtual time vcan and the virtual buses deliver a frame the instant it is sent. A real
bus does not: a frame takes ``frame_bits / bitrate`` seconds to cross it, only one frame is
on it at a time, and when it falls idle the pending frame with the lowest identifier wins
arbitration (non-preemptive: a frame being sent finishes first). ``Wire`` models that, plus
what the senders' software adds before a frame reaches the bus: a fixed latency, a jitter
drawn from a seeded distribution, and frame loss with a seeded probability.

Frame length (classic CAN, worst-case bit stuffing, Davis et al. 2007, "Controller Area
Network (CAN) schedulability analysis: refuted, revisited and revised", eq. 1):

    bits = 8 n + g + 13 + floor((g + 8 n - 1) / 4),   g = 34 (11-bit id) or 54 (29-bit id)

which is 55 + 10 n for an 11-bit id (135 bits for 8 bytes); the 13 include the 3-bit
interframe space, so back-to-back frames are ``bits / bitrate`` apart. Unstuffed, the same
frame is ``8 n + g + 13`` bits (111 for 8 bytes and an 11-bit id).

All times are integer nanoseconds, as in the runtime; a frame's timestamp on delivery is
the end of its transmission (what a receiving controller, or candump, would stamp).
"""

from __future__ import annotations

import heapq
import math
import random
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from nodekit.settings import nonnegative, probability, setting, validate, whole

if TYPE_CHECKING:
    import can

__all__ = ["BITRATES", "Wire", "WireConfig", "WireStats", "frame_bits"]

#: The classic CAN bitrates the bench offers by name.
BITRATES = (125_000, 250_000, 500_000, 1_000_000)


def frame_bits(data_bytes: int, *, extended: bool = False, stuffing: bool = True) -> int:
    """Bits on the wire for one classic CAN data frame of ``data_bytes`` (0-8), including the
    interframe space; ``stuffing``: the worst case of bit stuffing (Davis et al. 2007)."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"a classic CAN frame has 0 to 8 data bytes, got {data_bytes!r}")
    g = 54 if extended else 34
    bits = 8 * data_bytes + g + 13
    if stuffing:
        bits += (g + 8 * data_bytes - 1) // 4
    return bits


def _bitrate(value: int) -> int:
    if value not in BITRATES:
        raise ValueError(f"must be one of {', '.join(map(str, BITRATES))} bit/s, got {value!r}")
    return value


@dataclass(frozen=True)
class WireConfig:
    """What the bus adds. ``latency_s`` and ``jitter_s`` delay a frame before it competes
    for the bus (the sender's stack and queue); jitter is uniform in ``[0, jitter_s]``."""

    bitrate: int | None = setting(
        None,
        "CAN bitrate, bit/s (125000, 250000, 500000, 1000000): frames take their "
        "time on the bus and arbitrate by id; none: frames take no time (a pure latency)",
        check=_bitrate,
    )
    latency_s: float = setting(
        0.0, "fixed delay before a frame competes for the bus, s", check=nonnegative
    )
    jitter_s: float = setting(
        0.0, "added delay, uniform in [0, jitter_s], seeded, s", check=nonnegative
    )
    loss: float = setting(
        0.0, "probability that a frame is lost (never delivered)", check=probability
    )
    seed: int = setting(0, "seed of the jitter and loss draws", check=whole(0))
    stuffing: bool = setting(True, "worst-case bit stuffing (false: no stuff bits)")

    def __post_init__(self) -> None:
        validate(self)


@dataclass
class WireStats:
    """What the wire did: frames delivered and lost, and how busy the bus was."""

    delivered: int = 0
    lost: int = 0
    busy_ns: int = 0  #: total transmission time of the frames delivered
    #: total transmission time of every frame submitted and not lost: above the elapsed
    #: time, the bus is overloaded and its queue grows without bound
    offered_ns: int = 0
    pending: int = 0  #: frames submitted and not yet delivered (waiting or on the bus)
    max_wait_ns: int = 0  #: longest time a ready frame waited for the bus
    lost_by_id: dict[int, int] = field(default_factory=dict)

    def load(self, elapsed_s: float) -> float:
        """Bus load: the fraction of ``elapsed_s`` the bus was transmitting."""
        return self.busy_ns * 1e-9 / elapsed_s if elapsed_s > 0 else math.nan

    def offered_load(self, elapsed_s: float) -> float:
        """What the nodes asked of the bus over ``elapsed_s``: above 1, more than it can carry
        (``load`` then stays near 1 while frames queue and wait ever longer)."""
        return self.offered_ns * 1e-9 / elapsed_s if elapsed_s > 0 else math.nan

    def to_dict(self, elapsed_s: float) -> dict[str, object]:
        """JSON-ready, with the bus load over ``elapsed_s``."""
        return {
            "delivered": self.delivered,
            "lost": self.lost,
            "lost_by_id": {f"0x{k:X}": v for k, v in sorted(self.lost_by_id.items())},
            "load": self.load(elapsed_s),
            "offered_load": self.offered_load(elapsed_s),
            "pending": self.pending,
            "max_wait_us": self.max_wait_ns / 1000.0,
        }


class Wire:
    """One CAN bus between the nodes: submit frames as they are sent, take them back as the
    bus delivers them. The caller drives time: ``next_event_ns`` says when something
    happens next, ``advance(now_ns)`` makes it happen."""

    def __init__(self, config: WireConfig) -> None:
        import can  # here, not at the top: WireConfig is a settings section, read without it

        self._frame_type = can.Message
        self.config = c = config
        self._bit_ns = 1e9 / c.bitrate if c.bitrate else 0.0
        self._latency_ns = round(c.latency_s * 1e9)
        self._jitter_ns = round(c.jitter_s * 1e9)
        self._rng = random.Random(c.seed)
        self._seq = 0
        # (ready_ns, seq, duration_ns, msg) and (id, seq, ready_ns, duration_ns, msg): a
        # frame's time on the bus is computed once, when it is submitted.
        self._waiting: list[tuple[int, int, int, can.Message]] = []
        self._ready: list[tuple[int, int, int, int, can.Message]] = []
        self._sending: tuple[int, int, can.Message] | None = None  # (end_ns, duration, msg)
        self._free_ns = 0  # when the bus last fell idle
        self.stats = WireStats()

    def frame_ns(self, msg: can.Message) -> int:
        """How long ``msg`` occupies the bus, in ns."""
        bits = frame_bits(len(msg.data), extended=msg.is_extended_id, stuffing=self.config.stuffing)
        return round(bits * self._bit_ns)

    def submit(self, msg: can.Message, now_ns: int) -> None:
        """A node sent ``msg`` at ``now_ns``: it competes for the bus after the latency and
        jitter, unless it is lost."""
        c = self.config
        if c.loss and self._rng.random() < c.loss:
            self.stats.lost += 1
            self.stats.lost_by_id[msg.arbitration_id] = (
                self.stats.lost_by_id.get(msg.arbitration_id, 0) + 1
            )
            return
        duration = self.frame_ns(msg)
        self.stats.offered_ns += duration
        self.stats.pending += 1
        ready = now_ns + self._latency_ns
        if self._jitter_ns:
            ready += round(self._rng.random() * self._jitter_ns)
        self._seq += 1
        heapq.heappush(self._waiting, (ready, self._seq, duration, msg))

    def next_event_ns(self) -> int | None:
        """When the wire next needs ``advance``: a transmission ends, or the bus is idle and
        a frame becomes ready. ``None``: nothing pending."""
        if self._sending is not None:
            return self._sending[0]
        if self._ready:
            return self._free_ns
        if self._waiting:
            return max(self._waiting[0][0], self._free_ns)
        return None

    def advance(self, now_ns: int) -> list[can.Message]:
        """Run the bus up to ``now_ns``: finish transmissions, arbitrate among the frames
        ready when the bus falls idle. Returns the frames delivered, in bus order, each a
        copy stamped with the end of its transmission (seconds), with the submitted frame's
        ``channel``."""
        out: list[can.Message] = []
        while True:
            if self._sending is not None:
                end, duration, msg = self._sending
                if end > now_ns:
                    break
                self._sending = None
                self._free_ns = end
                self.stats.busy_ns += duration  # counted when done: the load of what was sent
                # ``channel`` goes through unchanged: a caller that drives several buses
                # through one wire (hilbench.gateway) tags each frame with it.
                out.append(
                    self._frame_type(
                        timestamp=end * 1e-9,
                        arbitration_id=msg.arbitration_id,
                        is_extended_id=msg.is_extended_id,
                        dlc=msg.dlc,
                        data=msg.data,
                        channel=msg.channel,
                    )
                )
                self.stats.delivered += 1
                self.stats.pending -= 1
            # Arbitration happens when the bus is idle; it can only be decided at an instant
            # already reached (a frame submitted later but ready as early could win).
            start = self._free_ns
            if not self._ready and self._waiting:
                start = max(start, self._waiting[0][0])
            if start > now_ns:
                break
            while self._waiting and self._waiting[0][0] <= start:
                ready, seq, duration, msg = heapq.heappop(self._waiting)
                heapq.heappush(self._ready, (msg.arbitration_id, seq, ready, duration, msg))
            if not self._ready:
                break
            _, _, ready, duration, msg = heapq.heappop(self._ready)
            self._sending = (start + duration, duration, msg)
            self.stats.max_wait_ns = max(self.stats.max_wait_ns, start - ready)
        return out
