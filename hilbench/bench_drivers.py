"""What runs a ``hilbench.testing.Bench``'s nodes: in virtual time (``VirtualDriver``: the
harness's runtime, instant by instant, with the faults) or against the clock
(``RealTimeDriver``: a runner thread per node, as ``hilbench run --realtime`` runs them).
See ``hilbench.testing`` for what a test sees of either."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

import can

from nodekit import RealTimeRunner, parse_bus_spec, single_threaded_blas

from .bench_frames import Frame
from .errors import BusOpenError, ConfigError
from .faults import Fault, FaultPlan
from .runtime import VirtualRuntime
from .scenario import BenchNodes, Scenario, open_bench_bus, open_bus_factory
from .wire import Wire

__all__ = ["STOPPED", "RealTimeDriver", "VirtualDriver"]

#: What a stopped bench says when asked to run.
STOPPED = "the bench is stopped: call bench.start(...) again"
_ECU = 2  # the ECU's place in BenchNodes.in_order()


class VirtualDriver:
    """Tester, plant and ECU in virtual time: the runtime over the nodes with ``faults``
    (``FaultPlan`` wraps the nodes when the runtime is built), the frames to ``listeners``."""

    def __init__(
        self,
        nodes: BenchNodes,
        scenario: Scenario,
        listeners: Sequence[can.Listener],
        faults: Sequence[Fault],
    ) -> None:
        self.nodes = nodes
        self.scenario = scenario
        self._listeners = list(listeners)
        self.faults = list(faults)
        self.runtime: VirtualRuntime | None = None
        self.plan: FaultPlan | None = None
        self.wire: Wire | None = None
        self.build()

    def build(self) -> None:
        """The virtual-time runtime over the nodes, with the faults so far."""
        nodes, scenario = self.nodes, self.scenario
        if self.runtime is not None:
            self.runtime.close()
            self.runtime = None
        self.plan = None
        if self.faults:
            tester = nodes.tester
            first: list[float] = []

            def step_time() -> float | None:
                """The first setpoint change: ``@step+`` windows stay where they began."""
                if not first and tester.command_time_s is not None:
                    first.append(tester.command_time_s)
                return first[0] if first else None

            try:
                self.plan = FaultPlan(
                    self.faults, nodes.db, step_time=step_time, factories={"ecu": nodes.make_ecu}
                )
                self.plan.check(nodes.in_order())
            except ValueError as err:
                raise ConfigError(f"faults: {err}") from None
        self.wire = Wire(scenario.wire) if scenario.wire is not None else None
        self.runtime = VirtualRuntime(
            nodes.in_order(),
            open_bus_factory(scenario),
            self._listeners,
            wire=self.wire,
            faults=self.plan,
        )

    def add_fault(self, fault: Fault) -> None:
        """Rebuild the runtime with ``fault`` too; as it was if the plan refuses it."""
        self.faults.append(fault)
        try:
            self.build()
        except ConfigError:
            self.faults.pop()
            self.build()
            raise

    def ecu(self) -> Any:
        """The ECU running now (a restarted one after a ``silence`` fault)."""
        if self.plan is not None and self.runtime is not None:
            return self.plan.node_of(self.runtime.nodes[_ECU])
        return self.nodes.ecu

    def run_through(self, t_ns: int) -> None:
        """Run every instant up to and including ``t_ns``."""
        runtime = self.runtime
        if runtime is None:
            raise ConfigError(STOPPED)
        runtime.run(t_ns * 1e-9)

    def next_event_ns(self) -> int:
        """The next instant at which anything happens (a node's deadline, a wire delivery)."""
        assert self.runtime is not None
        due = min(round(node.next_deadline() * 1e9) for node in self.runtime.nodes)
        if self.wire is not None:
            event = self.wire.next_event_ns()
            if event is not None:
                due = min(due, event)
        return due

    def close(self) -> None:
        if self.runtime is not None:
            runtime, self.runtime = self.runtime, None
            runtime.close()


class RealTimeDriver:
    """Plant, ECU and tester in threads against the clock, a recorder fed by a notifier.
    ``external_ecu``: no ECU thread; the ECU under test is on the bus already."""

    def __init__(
        self,
        nodes: BenchNodes,
        bus: str,
        listeners: Sequence[can.Listener],
        *,
        external_ecu: bool = False,
    ) -> None:
        try:
            spec = parse_bus_spec(bus)
        except ValueError as err:
            raise ConfigError(f"bench.start: bus: {err}") from None
        if spec.interface == "hilbench":
            raise ConfigError(
                "bench.start: bus hilbench is the virtual-time bus: give "
                "virtual:NAME (or socketcan:vcan0) with realtime=True"
            )
        single_threaded_blas()
        self.wall0_s = 0.0  #: wall-clock time of the tester's time 0
        self.buses: list[can.BusABC] = []
        self.notifier: can.Notifier | None = None
        self.runners: list[RealTimeRunner] = []
        self.threads: list[threading.Thread] = []
        try:
            self.buses.append(open_bench_bus(spec))
            self.notifier = can.Notifier(self.buses[0], list(listeners))
            here = [n for n in nodes.in_order() if not (external_ecu and n is nodes.ecu)]
            for node in here:
                self.buses.append(open_bench_bus(spec))
                # One grid for all: time 0 at the next 10 ms of the wall clock (not
                # the harness's whole second: a test waits 5 ms on average, not 500).
                self.runners.append(RealTimeRunner(node, self.buses[-1], align_s=0.01))
            self.threads = [
                threading.Thread(target=r.run, name=f"bench-{r.node.name}", daemon=True)
                for r in self.runners
            ]
            for thread in self.threads:
                thread.start()
            tester = self.runners[0]
            give_up = time.monotonic() + 5
            while tester.wall0_s is None and time.monotonic() < give_up:
                time.sleep(0.001)
            if tester.wall0_s is None:
                raise BusOpenError(f"bench.start: the tester's runner on {spec} did not start")
            # The bench starts at t = 0: wait for the shared grid's zero (at most 10 ms).
            time.sleep(max(0.0, tester.wall0_s - time.time()))
            self.wall0_s = tester.wall0_s
        except BaseException:
            self.close()
            raise

    def tester_now(self) -> float:
        """The tester's node time now (s): its clock's zero is its runner's ``wall0_s``."""
        return time.time() - self.wall0_s

    def plant_to_tester_s(self) -> float:
        """What to add to a plant time (s) for the tester's: each runner has its own zero."""
        plant, tester = self.runners[1], self.runners[0]
        assert plant.wall0_s is not None and tester.wall0_s is not None
        return plant.wall0_s - tester.wall0_s

    def poll(self, within_s: float, found: Callable[[], Frame | None]) -> Frame | None:
        """Ask ``found()`` every 2 ms for ``within_s`` of the wall clock: its frame, or None."""
        deadline = time.monotonic() + within_s
        while True:
            frame = found()
            if frame is not None:
                return frame
            if time.monotonic() > deadline:
                return None
            time.sleep(0.002)

    def close(self) -> None:
        """Stop the runners, join their threads, stop the notifier, shut the buses (idempotent)."""
        for runner in self.runners:
            runner.stop.set()
        for thread in self.threads:
            thread.join(timeout=5)
        self.threads = []
        if self.notifier is not None:
            self.notifier.stop()
            self.notifier = None
        while self.buses:
            self.buses.pop().shutdown()
