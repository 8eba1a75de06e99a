"""Replaying a recorded log into the ECU: software-in-the-loop regression of ECU logic.

A run's log holds every frame the ECU received (TankLevel, PumpSpeed, LevelSetpoint) at the
instant it reached the bus. ``replay`` puts the ECU node of a scenario, built exactly as a
run builds it (``build_nodes(scenario).make_ecu()``), on a virtual-time bus with a
``Player`` node that sends those frames again at their recorded times, and records what
the ECU sends. Nothing else runs: no plant, no tester. Comparing the replayed ECU's output
with the recorded one (``hilbench.diff``) then shows what a change to ``firmware_sim`` did,
on exactly the inputs of the original run.

Time. Nodes' deadlines are integer ns turned into float s (``ns * 1e-9``); the log has
microseconds. The player's instants are put on the same grid, ``round(t * 1e6) * 1000``
ns, so a recorded frame and an ECU deadline at the same instant compare equal, and the
player comes first among the nodes (as the tester and the plant come before the ECU in a
run): a frame recorded at an ECU instant is in the ECU's inbox then, as it was in the run.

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

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import can
from cantools.database.can import Database

from firmware_sim import PumpEcu

from .bounds import check_replay
from .errors import LogError
from .interrupt import deferred
from .logs import DecodedLog
from .recorder import Recorder
from .runtime import Node, RuntimeStats, VirtualRuntime
from .scenario import Scenario, build_nodes, open_bus_factory
from .wire import Wire, WireConfig

__all__ = [
    "Player",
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
    deadline would be), with the recorded id, flags and data unchanged."""

    name = "player"

    def __init__(self, frames: Sequence[tuple[int, can.Message]]) -> None:
        ordered = sorted(frames, key=lambda f: f[0])
        self._t = [t for t, _ in ordered]
        self._msgs = [
            can.Message(
                timestamp=t * 1e-9,
                arbitration_id=m.arbitration_id,
                is_extended_id=m.is_extended_id,
                dlc=m.dlc,
                data=m.data,
                is_remote_frame=m.is_remote_frame,
                is_fd=m.is_fd,
            )
            for t, m in ordered
        ]
        self._next = 0
        self.sent = 0

    def next_deadline(self) -> float:
        if self._next >= len(self._t):
            return float("inf")
        return self._t[self._next] * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        now_ns = round(now * 1e9)
        i = self._next
        while i < len(self._t) and self._t[i] <= now_ns:
            i += 1
        out, self._next = self._msgs[self._next : i], i
        self.sent += len(out)
        return out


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


@dataclass
class ReplayResult:
    """What one replay did."""

    log: Path  #: the replay's log: the replayed inputs and what the ECU sent
    inputs: int  #: recorded frames sent to the ECU
    end_s: float  #: the last recorded instant (the replay runs to it)
    ecu: PumpEcu  #: the replayed ECU (its counters, state)
    runtime: RuntimeStats
    note: str | None  #: what could not be replayed exactly (``replay_note``)


def replay(source: DecodedLog, scenario: Scenario, log_path: str | Path) -> ReplayResult:
    """Replay the frames of ``source`` the ECU receives into the ECU ``scenario`` builds,
    in virtual time up to ``source``'s last time stamp; record to ``log_path``."""
    nodes = build_nodes(scenario)
    nodes.truth.close()  # no plant runs: its probe has nothing to keep
    ecu = nodes.make_ecu()
    rx = ecu.rx_ids
    times = [f.t for f in source.frames if f.t == f.t]  # NaN stamps are not instants
    if not times:
        raise LogError(f"{source.path}: no frame has a time stamp to replay it at")
    if min(times) < 0:
        raise LogError(
            f"{source.path}: negative time stamps ({min(times):g} s): a replay "
            "starts at 0, as a run does (shift the log)"
        )
    # A last time stamp of 1e9 s (or inf) would replay for ever: refused first.
    check_replay(ecu, len(times), max(times), scenario.run.max_frames, str(source.path))
    frames = [
        (us_grid_ns(f.t), f.message)
        for f in source.frames
        if f.message is not None and (f.frame_id, f.extended) in rx and f.t == f.t
    ]
    if not frames:
        ids = ", ".join(f"0x{i:08X}" if ext else f"0x{i:03X}" for i, ext in sorted(rx))
        raise LogError(f"{source.path}: no frame the ECU receives (ids {ids}): nothing to replay")
    end_ns = us_grid_ns(max(times))
    player = Player(frames)
    wire = Wire(scenario.wire) if scenario.wire is not None else None
    node: Node = ecu if wire is None else WiredEcu(ecu, wire)
    recorder = Recorder(log_path, nodes.db.get_message_by_name("TankLevel"))
    try:
        with (
            VirtualRuntime([player, node], open_bus_factory(scenario), [recorder]) as runtime,
            deferred(),
        ):
            stats = runtime.run(end_ns * 1e-9)
    finally:
        recorder.stop()
    return ReplayResult(
        recorder.path, player.sent, end_ns * 1e-9, ecu, stats, replay_note(scenario.wire)
    )
