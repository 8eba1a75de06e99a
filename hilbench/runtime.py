"""The virtual-time runtime: a discrete-event loop over step-function nodes.

Each node has ``name``, ``next_deadline() -> float`` and
``step(now, inbox) -> list[can.Message]`` (see ``plant_sim.node``). Each node gets its own
python-can ``Bus`` on one shared channel; every frame a node returns is sent on its bus and
is in the other nodes' receive queues at once (vcan and the virtual buses add no wire time),
unless a ``hilbench.wire.Wire`` is given: then frames go to the wire when sent, and reach
everyone (listeners included) when the wire delivers them, stamped with that time. Each
node's bus then filters on the node's ``rx_ids``, so no node reads its own frames back.

The loop advances a simulated clock to the earliest deadline and steps every node due then,
in the order given, draining its bus into its inbox first. Order matters only for instants
where several nodes are due: pass sensors before the controller that reads them (the
tester, then the plant, then the ECU) and the ECU sees the level sampled at the same
instant, which is the paper's ideal sampled-data loop. No clock is read: same nodes, same
result, to the byte.

A ``hilbench.faults.FaultPlan`` (optional) sits between the nodes and the bus: the nodes it
touches are stepped through it, and a ``can.CanError`` from a node's ``send`` (a bus error,
injected or not) is counted in ``RuntimeStats.send_errors``: the frame is lost, the run
goes on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import can

from nodekit import filter_to_rx_ids

from .errors import RuntimeFault
from .interrupt import checkpoint
from .wire import Wire

if TYPE_CHECKING:
    from .faults import FaultPlan

__all__ = ["Node", "RuntimeStats", "VirtualRuntime"]


class Node(Protocol):
    """What the runtime needs of a node."""

    name: str

    def next_deadline(self) -> float: ...

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]: ...


@dataclass
class RuntimeStats:
    """What one ``run`` did."""

    events: int = 0  #: distinct instants stepped
    steps: int = 0  #: node steps
    frames_sent: int = 0
    send_errors: int = 0  #: sends that raised ``can.CanError`` (the frame is lost)
    end_s: float = 0.0  #: simulated time reached


class VirtualRuntime:
    """Steps ``nodes`` in virtual time over buses from ``open_bus``; feeds ``listeners``.

    Listeners get every frame in bus order, in batches (every 64 instants, and whenever
    ``run`` returns or raises), since nothing in virtual time waits for them.

    ``open_bus()`` returns a new python-can bus on the shared channel; the runtime opens one
    per node and one for the listeners (a recorder sees the bus as any other receiver
    would), and shuts them all down in ``close()``.
    """

    def __init__(
        self,
        nodes: Sequence[Node],
        open_bus: Callable[[], can.BusABC],
        listeners: Sequence[can.Listener] = (),
        wire: Wire | None = None,
        faults: FaultPlan | None = None,
    ) -> None:
        if not nodes:
            raise ValueError("the runtime needs at least one node")
        self.faults = faults
        self.nodes = list(nodes) if faults is None else faults.wrap(nodes)
        self.listeners = list(listeners)
        self._handlers = [listener.on_message_received for listener in self.listeners]
        self._buses: list[can.BusABC] = []
        try:
            self._listen_bus = open_bus()
            self._buses.append(self._listen_bus)
            for node in self.nodes:
                bus = open_bus()
                self._buses.append(bus)
                if wire is not None:  # the wire's bus sends every frame to every node
                    filter_to_rx_ids(node, bus)
            self._wire_bus = open_bus() if wire is not None else None
            if self._wire_bus is not None:
                self._buses.append(self._wire_bus)
        except BaseException:
            self.close()
            raise
        self.wire = wire
        self.now = 0.0
        self.stats = RuntimeStats()

    # The virtual-time event loop, kept whole: it runs once per simulated instant and once
    # per node step, where a helper call each time costs measurable speed.
    def run(self, until_s: float) -> RuntimeStats:  # noqa: C901
        """Advance simulated time through every deadline up to and including ``until_s``."""
        nodes = self.nodes
        # Bound methods looked up once: this loop runs once per simulated instant.
        deadline_of = [node.next_deadline for node in nodes]
        wire = self.wire
        now_ns = 0  # the instant in ns, for the wire (frames are submitted at it)
        sends: list[Callable[[can.Message], None]] = [bus.send for bus in self._buses[1:]]
        if wire is not None:
            assert self._wire_bus is not None
            wire_send = self._wire_bus.send

            def submit(msg: can.Message) -> None:
                wire.submit(msg, now_ns)

            sends = [submit for _ in nodes]
        if self.faults is not None:
            plan = self.faults
            sends = [
                plan.guard(node.name, send, lambda: self.now) for node, send in zip(nodes, sends)
            ]
        per_node = [
            (node.step, bus.recv, send) for node, bus, send in zip(nodes, self._buses[1:], sends)
        ]
        stats = self.stats
        deliver = self._deliver
        steps = frames = errors = 0
        # A node's deadline changes only when it is stepped: ask again only then.
        deadlines = [deadline() for deadline in deadline_of]
        indices = range(len(nodes))
        try:
            while True:
                now = min(deadlines)
                if wire is not None:
                    event = wire.next_event_ns()
                    if event is not None and event * 1e-9 < now:
                        now = event * 1e-9
                if now > until_s:
                    break
                if now <= self.now and stats.events:
                    # Every node due at self.now was stepped then: one did not move on.
                    stuck = [n.name for n, d in zip(nodes, deadlines) if d <= self.now]
                    raise RuntimeFault(
                        f"node {', '.join(stuck)} did not advance past t = {self.now} s"
                    )
                checkpoint()  # an interrupted run stops here, between two whole instants
                self.now = now
                stats.events += 1
                if wire is not None:  # what the bus delivered by now, before anyone steps
                    now_ns = round(now * 1e9)
                    for delivered in wire.advance(now_ns):
                        wire_send(delivered)
                for i in indices:
                    if deadlines[i] != now:
                        continue
                    step, recv, send = per_node[i]
                    inbox = []
                    while (msg := recv(0.0)) is not None:
                        inbox.append(msg)
                    out = step(now, inbox)
                    for msg in out:
                        try:
                            send(msg)
                        except can.CanError:  # a bus error: the frame is lost, counted
                            errors += 1
                    deadlines[i] = deadline_of[i]()
                    steps += 1
                    frames += len(out)
                if wire is not None:  # frames ready now compete for the bus now
                    for delivered in wire.advance(now_ns):
                        wire_send(delivered)
                if stats.events & 63 == 0:  # listeners are fed every 64 instants, and at the end
                    deliver()
        finally:
            # Frames already sent reach the listeners even if a node raised (Ctrl-C
            # included): an interrupted run leaves a log of everything that was sent.
            deliver()
            stats.steps += steps
            stats.frames_sent += frames
            stats.send_errors += errors
        stats.end_s = self.now
        return stats

    def _deliver(self) -> None:
        """Hand every frame on the bus since the last call to each listener, in order."""
        recv = self._listen_bus.recv
        handlers = self._handlers
        while (msg := recv(0.0)) is not None:
            for handler in handlers:
                handler(msg)

    def close(self) -> None:
        """Shut down every bus (idempotent); listeners are the caller's to stop."""
        while self._buses:
            self._buses.pop().shutdown()

    def __enter__(self) -> VirtualRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
