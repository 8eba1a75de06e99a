"""Replaying a recorded log into the ECU: software-in-the-loop regression of ECU logic.

A run's log holds every frame the ECU received (TankLevel, PumpSpeed, LevelSetpoint) at the
instant it reached the bus. ``replay`` puts the ECU node of a scenario, built exactly as a
run builds it (``build_nodes(scenario).make_ecu()``), on a virtual-time bus with a
``Player`` node that sends those frames again at their recorded times, and records what
the ECU sends. Nothing else runs: no plant, no tester. Comparing the replayed ECU's output
with the recorded one (``hilbench.diff``) then shows what a change to ``firmware_sim`` did,
on exactly the inputs of the original run.

Time. The replay's virtual 0 is the whole second at or before the log's first time stamp
(a bench log's 0, whose ECU deadlines it keeps; a ``candump -L`` capture's epoch second),
and what it records is shifted back onto the log's time base, so the diff compares like
with like. Nodes' deadlines are integer ns turned into float s (``ns * 1e-9``); the log
has microseconds. The player's instants are put on the same grid, ``round(t * 1e6) *
1000`` ns from that 0, so a recorded frame and an ECU deadline at the same instant compare
equal, and the player comes first among the nodes (as the tester and the plant come
before the ECU in a run): a frame recorded at an ECU instant is in the ECU's inbox then,
as it was in the run. A log whose time goes backwards, or jumps ahead more than
``MAX_GAP_S``, is refused (``LogError`` naming the line); frames whose stamp is not a
finite number are not sent.

The wire. A run with a wire model recorded each frame when the wire delivered it, so the
inputs need no wire again. The ECU's own frames were recorded when *they* were delivered:
with ``wire`` given, the ECU's output goes through a ``Wire`` of the run's settings before
it is recorded (``WiredEcu``). For a fixed latency (no bitrate, jitter or loss) that is
exact. What cannot be replayed exactly, and is reported by ``replay_note``:

- with a bitrate, the ECU's frames competed in the run with the plant's and tester's
  frames for the bus; here they compete only with each other;
- jitter and loss are seeded draws over every frame of the run, in the run's order; here
  only the ECU's frames draw, so the draws differ;
- jitter also puts delivery times between microseconds: the log rounds them, so a frame
  delivered up to 0.5 us after an ECU deadline is replayed at that deadline (one period
  early for the ECU).
"""

from __future__ import annotations

import copy
import math
from array import array
from collections.abc import Collection, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Database

from firmware_sim import PumpEcu

from .bounds import check_replay
from .errors import LogError
from .interrupt import deferred
from .logs import DecodedLog, LogScan, scan_log
from .recorder import Recorder
from .runtime import Node, RuntimeStats, VirtualRuntime
from .scenario import Scenario, build_nodes, open_bus_factory
from .wire import Wire, WireConfig

__all__ = [
    "Player",
    "MAX_GAP_S",
    "ReplayResult",
    "WiredEcu",
    "ecu_messages",
    "replay",
    "replay_note",
    "us_grid_ns",
]

#: The node name the DBC gives the ECU as a sender.
ECU_NODE = "ECU"


def us_grid_ns(t_s: float) -> int:
    """A log's time stamp (s, microsecond resolution) as integer ns on the microsecond grid."""
    return round(t_s * 1e6) * 1000


def ecu_messages(db: Database) -> list[str]:
    """The messages the DBC says the ECU sends, in DBC order: what a replay reproduces."""
    return [m.name for m in db.messages if ECU_NODE in m.senders]


class Player:
    """A node that sends recorded frames at their recorded instants.

    ``frames`` are ``(t_ns, message)``; they are sent in time order (stable: frames of one
    instant in log order), each a copy stamped ``t_ns * 1e-9`` (the float a node's own
    deadline would be), with the recorded id, flags and data unchanged. They are kept in
    arrays (about 30 bytes a frame), not as messages: ``frames`` may be a generator over a
    log of millions of frames, and the messages are built when they are sent."""

    name = "player"

    def __init__(self, frames: Iterable[tuple[int, can.Message]]) -> None:
        t, ids, flags, dlcs, ends = array("q"), array("L"), array("B"), array("B"), array("Q")
        data = bytearray()
        for t_ns, m in frames:
            t.append(t_ns)
            ids.append(m.arbitration_id)
            flags.append(
                m.is_extended_id * _EXT
                | m.is_remote_frame * _REMOTE
                | m.is_fd * _FD
                | m.bitrate_switch * _BRS
                | m.error_state_indicator * _ESI
            )
            dlcs.append(m.dlc)
            data += m.data
            ends.append(len(data))
        times = np.frombuffer(t, dtype=np.int64) if t else np.zeros(0, dtype=np.int64)
        in_order = bool(np.all(np.diff(times) >= 0))
        self._order = None if in_order else np.argsort(times, kind="stable")
        self._t = times if in_order else times[self._order]
        self._ids, self._flags, self._dlcs, self._ends, self._data = ids, flags, dlcs, ends, data
        self._next = 0
        self.sent = 0

    def __len__(self) -> int:
        return len(self._t)

    def _message(self, i: int) -> can.Message:
        k = i if self._order is None else int(self._order[i])
        f = self._flags[k]
        return can.Message(
            timestamp=int(self._t[i]) * 1e-9,
            arbitration_id=self._ids[k],
            is_extended_id=bool(f & _EXT),
            dlc=self._dlcs[k],
            data=self._data[self._ends[k - 1] if k else 0 : self._ends[k]],
            is_remote_frame=bool(f & _REMOTE),
            is_fd=bool(f & _FD),
            bitrate_switch=bool(f & _BRS),
            error_state_indicator=bool(f & _ESI),
        )

    def next_deadline(self) -> float:
        if self._next >= len(self._t):
            return float("inf")
        return int(self._t[self._next]) * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        now_ns = round(now * 1e9)
        i = self._next
        while i < len(self._t) and self._t[i] <= now_ns:
            i += 1
        out = [self._message(k) for k in range(self._next, i)]
        self._next = i
        self.sent += len(out)
        return out


_EXT, _REMOTE, _FD, _BRS, _ESI = 1, 2, 4, 8, 16


class WiredEcu:
    """The ECU behind a ``Wire``: what it sends reaches the bus when the wire delivers it.

    The wrapper is due at the ECU's deadlines and at the wire's events; frames that arrive
    in between are held and handed to the ECU at its own deadline, as the runtime would have
    left them on its bus (the ECU stamps what it accepts with the instant it is stepped)."""

    name = "ecu"

    def __init__(self, ecu: PumpEcu, wire: Wire) -> None:
        self.ecu = ecu
        self.wire = wire
        self.rx_ids = ecu.rx_ids
        self._held: list[can.Message] = []

    def next_deadline(self) -> float:
        due = self.ecu.next_deadline()
        event = self.wire.next_event_ns()
        return due if event is None or event * 1e-9 >= due else event * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        self._held.extend(inbox)
        now_ns = round(now * 1e9)
        if self.ecu.next_deadline() == now:
            held, self._held = self._held, []
            for msg in self.ecu.step(now, held):
                self.wire.submit(msg, now_ns)
        return self.wire.advance(now_ns)


def replay_note(wire: WireConfig | None) -> str | None:
    """Why a replay with this wire cannot reproduce the ECU's frame times exactly (None: it
    can)."""
    if wire is None:
        return None
    parts = []
    if wire.bitrate is not None:
        parts.append("the bitrate's arbitration against the recorded plant and tester frames")
    if wire.jitter_s or wire.loss:
        parts.append("the wire's seeded jitter and loss draws (here only the ECU's frames draw)")
    if not parts:
        return None
    return "not replayed exactly: " + "; ".join(parts) + " (see hilbench.replay)"


#: The longest step between two frames' time stamps a replay runs through, s. A replay
#: steps the ECU through every instant of the log; a longer step is a stamp far ahead of
#: the others (a broken one, or two captures joined) and is refused, naming the line.
MAX_GAP_S = 60.0


@dataclass
class ReplayResult:
    """What one replay did."""

    log: Path  #: the replay's log: the replayed inputs and what the ECU sent
    inputs: int  #: recorded frames sent to the ECU
    end_s: float  #: the last recorded instant (the replay runs to it), the log's time base
    ecu: PumpEcu  #: the replayed ECU (its counters, state)
    runtime: RuntimeStats
    note: str | None  #: what could not be replayed exactly (``replay_note``)
    #: the recorded log as read (its problems, counts, time stamps per id)
    source: DecodedLog
    start_s: float  #: the replay's virtual 0 on the log's time base (see ``_Inputs``)


class _Inputs:
    """The frames of a scanned log the ECU receives, as ``(t_ns, message)`` from the
    whole second at or before the first frame (``origin_us``: a run's 0 stays 0, so the
    ECU's deadlines are the run's; a capture's epoch second); ``LogError`` at a
    frame whose time goes backwards or jumps ahead more than ``MAX_GAP_S``. Frames whose
    stamp is not finite are not instants: they are not sent (the reader reports them)."""

    def __init__(self, scan: LogScan, rx: Collection[tuple[int, bool]]) -> None:
        self.scan = scan
        self.rx = rx
        self.origin_us: int | None = None
        self.last_us = 0

    def __iter__(self) -> Iterator[tuple[int, can.Message]]:
        log, last = self.scan.log, math.nan
        for f in self.scan:
            _in_time_order(log)  # this frame, or one the scan skipped (a remote frame)
            if not math.isfinite(f.t):
                continue
            where = f"{log.path}: {log.unit} {f.position}"
            if f.t - last > MAX_GAP_S:
                raise LogError(
                    f"{where}: {f.t - last:.6f} s after the frame before it: a replay runs "
                    f"every instant between them (at most {MAX_GAP_S:g} s; a stamp far "
                    "ahead, or two captures joined? cut the log there)"
                )
            last = f.t
            us = round(f.t * 1e6)
            if self.origin_us is None:
                self.origin_us = us // 1_000_000 * 1_000_000
            self.last_us = us
            if f.message is not None and (f.frame_id, f.extended) in self.rx:
                yield (us - self.origin_us) * 1000, f.message
        _in_time_order(log)  # the last lines: frames the scan skipped


def _in_time_order(log: DecodedLog) -> None:
    """``LogError`` at the first stamp of ``log`` read so far that went backwards, whether
    its frame is replayed or not: a replay sends the frames in time order, and a log out of
    order is not one recording."""
    if log.backwards.count:
        position, t, before = log.backwards.first[0]
        raise LogError(
            f"{log.path}: {log.unit} {position}: time goes backwards ({t:.6f} s after "
            f"{before:.6f} s): a replay sends the frames in time order, as they were recorded"
        )


class _Shifted(can.Listener):
    """Passes each frame to ``listener`` stamped ``origin_ns`` later: the replay runs from
    virtual 0, its log is on the recorded log's time base (an epoch capture's too)."""

    def __init__(self, listener: can.Listener, origin_ns: int) -> None:
        self.listener = listener
        self.origin_ns = origin_ns

    def on_message_received(self, msg: can.Message) -> None:
        shifted = copy.copy(msg)
        # int / int is correctly rounded: the log's microseconds survive an epoch origin
        shifted.timestamp = (self.origin_ns + round(msg.timestamp * 1e9)) / 1_000_000_000
        self.listener.on_message_received(shifted)


def replay(
    source: str | Path | DecodedLog, scenario: Scenario, log_path: str | Path
) -> ReplayResult:
    """Replay the frames of the log ``source`` (a path, or a ``DecodedLog`` whose file is
    read again) that the ECU receives into the ECU ``scenario`` builds, in virtual time
    from the whole second of the log's first time stamp to its last; record to
    ``log_path``, on the log's time base. The log is streamed once (``ReplayResult.source``
    is it, read)."""
    nodes = build_nodes(scenario)
    nodes.truth.close()  # no plant runs: its probe has nothing to keep
    ecu = nodes.make_ecu()
    path = source.path if isinstance(source, DecodedLog) else Path(source)
    scan = scan_log(path, nodes.db)
    inputs = _Inputs(scan, ecu.rx_ids)
    player = Player(inputs)
    if inputs.origin_us is None:
        raise LogError(f"{path}: no frame has a time stamp to replay it at")
    if not len(player):
        ids = ", ".join(f"0x{i:08X}" if ext else f"0x{i:03X}" for i, ext in sorted(ecu.rx_ids))
        raise LogError(f"{path}: no frame the ECU receives (ids {ids}): nothing to replay")
    end_ns = (inputs.last_us - inputs.origin_us) * 1000
    # A log that goes on for 1e9 s in steps of under MAX_GAP_S would replay for ever too.
    check_replay(ecu, len(player), end_ns * 1e-9, scenario.run.max_frames, str(path))
    wire = Wire(scenario.wire) if scenario.wire is not None else None
    node: Node = ecu if wire is None else WiredEcu(ecu, wire)
    recorder = Recorder(log_path, nodes.db.get_message_by_name("TankLevel"))
    origin_ns = inputs.origin_us * 1000
    listener: can.Listener = recorder if origin_ns == 0 else _Shifted(recorder, origin_ns)
    try:
        with (
            VirtualRuntime([player, node], open_bus_factory(scenario), [listener]) as runtime,
            deferred(),
        ):
            stats = runtime.run(end_ns * 1e-9)
    finally:
        recorder.stop()
    return ReplayResult(
        recorder.path,
        player.sent,
        inputs.last_us * 1e-6,
        ecu,
        stats,
        replay_note(scenario.wire),
        scan.log,
        inputs.origin_us * 1e-6,
    )
