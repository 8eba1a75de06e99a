"""Tests of ECU logic against the bench, from code: ``Bench``, the library behind the pytest
fixture ``bench`` (``hilbench.pytest_plugin``, installed with hilbench).

A ``Bench`` runs the same tester, plant and ECU as ``hilbench run`` (``build_nodes``), in
virtual time by default, with the tester under the test's control instead of a scheduled
step: it sends ``LevelSetpoint`` every cycle (and at once on a change) with the setpoint and
mode the test last set. The test advances time, sends frames, reads decoded signals and the
ECU's state, waits for frames (``expect``) and measures the step (``metrics``). It is modelled
on cantools' ``Tester`` (``send``, ``expect``, signals by name), but nothing waits: 60
simulated seconds at the DBC's cycle times (a 10 ms ECU) take a fraction of a second.

Time: ``bench.now`` is where the test stands. Every instant before it has run, none at or
after it: a setpoint set or a frame sent at ``now`` goes out at that instant, before the
plant and the ECU step then (as the harness's tester's step does), so an ECU due at that
instant already sees it. ``advance(dt)`` runs the instants in ``[now, now + dt)``;
``expect(..., within=w)`` runs them one at a time up to ``now + w`` (inclusive) and stops
after the first that brought a matching frame (``now`` is then the next instant due).

Values: ``signal("Message.Signal")`` is the latest frame's value, a choice name (``"RUN"``)
where the DBC gives the signal a value table; ``series`` gives numbers (choices as their
numbers). ``expect`` compares a number within half a DBC step of the signal (the values
that encode to the same raw value) or, for float signals, to a relative 1e-6 (float32's
precision); a choice by name; or any value by a function of it that returns true.

Real time (``start(realtime=True, bus="virtual:NAME")``): the plant and the ECU run
against the clock in threads (``nodekit.RealTimeRunner``), as ``hilbench run --realtime``
runs them; the bench is the tester. ``advance`` then sleeps, ``expect`` polls, and a new
setpoint goes out at the tester's next wake-up (at most one LevelSetpoint cycle, 100 ms,
later: the runner sleeps until its node's next deadline); ``send`` goes out at once, from
the test's thread. The ECU's task runs 1 ms after the sensors' sample (the model's default,
in both time bases) unless ``ecu.phase_s`` is given. Faults are virtual time only.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields, replace
from itertools import count
from pathlib import Path
from typing import Any, Self

import can
import numpy as np
import pump_dbc
from cantools.database.can import Database, Message, Signal
from cantools.database.errors import EncodeError

from nodekit import RealTimeRunner, parse_bus_spec, single_threaded_blas

from .columns import signal_column
from .dbc import message_named, qualified_signal, signal_named
from .errors import BusOpenError, ConfigError
from .faults import Fault, FaultPlan, parse_fault
from .metrics import StepMetrics, step_metrics
from .recorder import Recorder
from .runtime import VirtualRuntime
from .scenario import BenchNodes, Scenario, build_nodes, open_bench_bus, open_bus_factory, slug
from .settings import PRESETS, RENAMED
from .tester import Tester
from .wire import Wire

__all__ = ["PAPER_TIMING", "Bench", "Frame"]

#: The paper's timing (``bench.start(settings=PAPER_TIMING)``, the ``paper`` preset): ECU
#: and sensors every 1 ms, the task at the sample, where Table I's PID controllers meet the
#: criteria (at the DBC's 10 ms they overshoot 5-9 %).
PAPER_TIMING: dict[str, Any] = dict(PRESETS["paper"])
#: Settings the test drives itself, through ``set_setpoint`` and ``advance``.
_DRIVEN = ("run.step_at_s", "run.setpoint_m", "run.duration_s")
_ECU = 2  # the ECU's place in BenchNodes.in_order()
_channels = count(1)  # each bench its own virtual-time channel: benches never hear each other


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its time (s), message name and signals (choices by name).
    ``frame["Signal"]`` is ``frame.signals["Signal"]``."""

    t: float
    name: str
    signals: dict[str, float | str]

    def __getitem__(self, signal: str) -> float | str:
        return self.signals[signal]


class _Frames(can.Listener):
    """Every frame's time and payload, per id, as the bus delivered them (decoded on demand).

    In real time a notifier thread appends while the test reads: a reader takes the
    shorter of the two lists, so it never sees a time without its payload."""

    def __init__(self) -> None:
        self.by_id: dict[int, tuple[list[float], list[bytes]]] = {}
        #: subtracted from the stamps on reading: in real time the bus stamps frames with
        #: the wall clock, and the bench's times are the tester's (0 at its runner's start)
        self.offset_s = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        entry = self.by_id.get(msg.arbitration_id)
        if entry is None:
            entry = self.by_id[msg.arbitration_id] = ([], [])
        entry[0].append(msg.timestamp)
        entry[1].append(bytes(msg.data))

    def get(self, frame_id: int, start: int = 0) -> tuple[list[float], list[bytes]]:
        """Times and payloads of the frames of ``frame_id`` from the ``start``-th on."""
        t, data = self.by_id.get(frame_id, ([], []))
        n = min(len(t), len(data))
        offset = self.offset_s
        return ([x - offset for x in t[start:n]] if offset else t[start:n]), data[start:n]

    def count(self, frame_id: int) -> int:
        t, data = self.by_id.get(frame_id, ([], []))
        return min(len(t), len(data))


class _RealTime:
    """Plant, ECU and tester in threads against the clock, a recorder fed by a notifier."""

    def __init__(self, nodes: BenchNodes, bus: str, listeners: Sequence[can.Listener]) -> None:
        try:
            spec = parse_bus_spec(bus)
        except ValueError as err:
            raise ConfigError(f"bench.start: bus: {err}") from None
        if spec.interface == "hilbench":
            raise ConfigError("bench.start: bus hilbench is the virtual-time bus: give "
                              "virtual:NAME (or socketcan:vcan0) with realtime=True")
        single_threaded_blas()
        self.wall0_s = 0.0  #: wall-clock time of the tester's time 0
        self.buses: list[can.BusABC] = []
        self.notifier: can.Notifier | None = None
        self.runners: list[RealTimeRunner] = []
        self.threads: list[threading.Thread] = []
        try:
            self.buses.append(open_bench_bus(spec))
            self.notifier = can.Notifier(self.buses[0], list(listeners))
            for node in nodes.in_order():
                self.buses.append(open_bench_bus(spec))
                # One grid for all three: time 0 at the next 10 ms of the wall clock (not
                # the harness's whole second: a test waits 5 ms on average, not 500).
                self.runners.append(RealTimeRunner(node, self.buses[-1], align_s=0.01))
            self.threads = [threading.Thread(target=r.run, name=f"bench-{r.node.name}",
                                             daemon=True) for r in self.runners]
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


class Bench:
    """A bench under a test's control. ``directory``: where the candump logs go (one per
    ``start``). See the module docstring for time, values and real time."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._nodes: BenchNodes | None = None
        self._runtime: VirtualRuntime | None = None
        self._realtime: _RealTime | None = None
        self._recorder: Recorder | None = None
        self._frames = _Frames()
        self._faults: list[Fault] = []
        self._plan: FaultPlan | None = None
        self._wire: Wire | None = None
        self._codecs: dict[str, pump_dbc.FrameCodec] = {}
        self._now_ns = 0
        self._runs = 0
        self.scenario: Scenario | None = None

    # -- starting and stopping -------------------------------------------------------------

    def start(self, scenario: Scenario | None = None, /, *, realtime: bool = False,
              bus: str = "virtual:hilbench-bench",
              settings: Mapping[str, Any] | Iterable[tuple[str, Any]] = (),
              **sections: Any) -> Self:
        """Build the nodes and start at t = 0, the setpoint at ``run.setpoint_before_m``
        (0 m) in AUTO (OPEN_LOOP with ``run.open_loop``). ``scenario`` (default: the
        model's, the paper's PID 12/15/3 at the DBC's 10 ms) is taken as it is, its
        ``run.step_at_s``, ``run.setpoint_m`` and ``run.duration_s`` unused: the test drives
        them. ``sections``: whole sections to replace (``ecu=EcuConfig(kp=9)``); ``settings``:
        dotted paths (``{"ecu.kp": 9, "ecu.period_s": 0.001}``; ``PAPER_TIMING``), applied
        last. Starting again stops the run before (its log stays) and begins a new one at
        t = 0."""
        if scenario is None:
            scenario = Scenario(name="bench")
        elif not isinstance(scenario, Scenario):
            raise ConfigError(f"bench.start: expected a hilbench Scenario, got {scenario!r}")
        names = [f.name for f in fields(Scenario)]
        for key in sections:
            if key in RENAMED:
                raise ConfigError(f"bench.start: {key}= is now the setting {RENAMED[key]!r}: "
                                  f"bench.start(settings={{{RENAMED[key]!r}: ...}})")
            if key not in names:
                raise ConfigError(f"bench.start: no scenario section {key!r} (sections: "
                                  f"{', '.join(names)})")
        pairs = list(settings.items() if isinstance(settings, Mapping) else settings)
        driven = [p for p, _ in pairs if p in _DRIVEN]
        if driven:
            raise ConfigError(f"bench.start: {driven[0]} is the test's to drive: call "
                              "bench.set_setpoint(...) and bench.advance(...)")
        try:
            scenario = replace(scenario, **sections).with_settings(pairs)
        except (TypeError, ValueError, ConfigError) as err:
            raise ConfigError(f"bench.start: {err}") from None
        if realtime and scenario.faults:
            raise ConfigError("bench.start: faults are virtual time only (hilbench.faults)")
        if realtime and scenario.wire is not None:
            raise ConfigError("bench.start: a wire model in real time needs a gateway: use "
                              "`hilbench run --realtime` with the wire options")
        self.stop()
        if not realtime:  # a channel of its own (hilbench's bus is per process, by name)
            scenario = scenario.with_settings([("run.channel",
                                                f"hilbench-bench-{next(_channels)}")])
        nodes = build_nodes(scenario)
        # The test drives the setpoint: the same tester, without the scheduled step.
        nodes.tester = Tester(nodes.db, step_at_s=None,
                              setpoint_before_m=scenario.run.setpoint_before_m,
                              mode="OPEN_LOOP" if scenario.run.open_loop else "AUTO")
        self._runs += 1
        name = slug(scenario.label) or "bench"
        log = self.directory / (f"{name}.log" if self._runs == 1 else f"{name}-{self._runs}.log")
        self.scenario = scenario
        self._nodes = nodes
        self._frames = _Frames()
        self._codecs = {}
        self._now_ns = 0
        self._plan = None
        self._faults = list(scenario.faults)
        self._recorder = Recorder(log, nodes.db.get_message_by_name("TankLevel"))
        try:
            if realtime:
                self._realtime = _RealTime(nodes, bus, [self._recorder, self._frames])
                self._frames.offset_s = self._realtime.wall0_s
            else:
                self._build_runtime()
        except BaseException:
            self.stop()
            raise
        return self

    def _build_runtime(self) -> None:
        """The virtual-time runtime over the nodes, with the faults so far."""
        nodes, scenario = self._require(), self.scenario
        assert scenario is not None and self._recorder is not None
        if self._runtime is not None:
            self._runtime.close()
            self._runtime = None
        self._plan = None
        if self._faults:
            tester = nodes.tester
            first: list[float] = []

            def step_time() -> float | None:
                """The first setpoint change: ``@step+`` windows stay where they began."""
                if not first and tester.command_time_s is not None:
                    first.append(tester.command_time_s)
                return first[0] if first else None

            try:
                self._plan = FaultPlan(self._faults, nodes.db, step_time=step_time,
                                       factories={"ecu": nodes.make_ecu})
                self._plan.check(nodes.in_order())
            except ValueError as err:
                raise ConfigError(f"faults: {err}") from None
        self._wire = Wire(scenario.wire) if scenario.wire is not None else None
        self._runtime = VirtualRuntime(nodes.in_order(), open_bus_factory(scenario),
                                       [self._recorder, self._frames], wire=self._wire,
                                       faults=self._plan)

    def inject(self, spec: str | Fault) -> None:
        """Add a fault (a ``hilbench.faults`` spec, e.g. ``"drop:TankLevel@2-"``) before time
        has started. A running bench cannot take one: ``FaultPlan`` wraps the nodes when the
        runtime is built, and rebuilding it mid-run would lose the faults' state (delayed
        frames, a node that is down): give it to ``start(faults=[...])`` with its window."""
        self._require()
        if self._realtime is not None:
            raise ConfigError("bench.inject: faults are virtual time only")
        if self._runtime is None:
            raise ConfigError("the bench is stopped: call bench.start(...) again")
        if self._runtime.stats.events:
            raise ConfigError(
                f"bench.inject: the bench has run to t = {self.now:g} s; a fault cannot be added "
                "to a running bench: give it to bench.start(faults=[...]) with a window, "
                "e.g. 'drop:TankLevel@2-'")
        try:
            fault = spec if isinstance(spec, Fault) else parse_fault(spec)
        except ValueError as err:
            raise ConfigError(f"bench.inject: {err}") from None
        self._faults.append(fault)
        try:
            self._build_runtime()
        except ConfigError:
            self._faults.pop()
            self._build_runtime()
            raise

    def stop(self) -> None:
        """Stop everything (threads, buses) and close the log; idempotent. The fixture calls
        it at the end of every test, passed or failed."""
        errors: list[BaseException] = []
        for close in (self._close_realtime, self._close_runtime, self._close_recorder):
            try:
                close()
            except BaseException as err:  # noqa: BLE001 - every resource gets its chance to close
                errors.append(err)
        if self._nodes is not None:
            self._nodes.truth.close()
        if errors:
            raise errors[0]

    def _close_realtime(self) -> None:
        if self._realtime is not None:
            realtime, self._realtime = self._realtime, None
            self._now_ns = round(realtime.tester_now() * 1e9)  # where it stopped
            realtime.close()

    def _close_runtime(self) -> None:
        if self._runtime is not None:
            runtime, self._runtime = self._runtime, None
            runtime.close()

    def _close_recorder(self) -> None:
        if self._recorder is not None:
            self._recorder.stop()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- what the bench is made of ---------------------------------------------------------

    def _require(self) -> BenchNodes:
        if self._nodes is None:
            raise ConfigError("the bench is not started: call bench.start(...) first")
        return self._nodes

    @property
    def db(self) -> Database:
        """The DBC the run uses."""
        return self._require().db

    @property
    def nodes(self) -> BenchNodes:
        """Tester, plant and ECU as built (``bench.ecu`` is the ECU running now)."""
        return self._require()

    @property
    def ecu(self) -> Any:
        """The ``PumpEcu`` running now (a restarted one after a ``silence`` fault): its
        ``counters``, ``state``, ``pid``."""
        nodes = self._require()
        if self._plan is not None and self._runtime is not None:
            return self._plan.node_of(self._runtime.nodes[_ECU])
        return nodes.ecu

    @property
    def log(self) -> Path:
        """The candump log of this run (complete once the bench is stopped)."""
        self._require()
        assert self._recorder is not None
        return self._recorder.path

    @property
    def now(self) -> float:
        """Where the test stands, s (node time of the tester in real time)."""
        self._require()
        if self._realtime is not None:
            return self._realtime.tester_now()
        return self._now_ns * 1e-9

    @property
    def setpoint_time(self) -> float | None:
        """When the last setpoint change went out (s), or None."""
        return self._require().tester.command_time_s

    # -- driving time ----------------------------------------------------------------------

    def advance(self, seconds: float) -> None:
        """Run ``seconds`` of time: virtual (instants in ``[now, now + seconds)``), or in real
        time a sleep of that long."""
        self._require()
        if not (isinstance(seconds, (int, float)) and not isinstance(seconds, bool)
                and math.isfinite(seconds) and seconds >= 0):
            raise ConfigError(f"bench.advance: seconds must be a finite number >= 0, "
                              f"got {seconds!r}")
        if self._realtime is not None:
            time.sleep(seconds)
            return
        target = self._now_ns + round(seconds * 1e9)
        if target > self._now_ns:
            self._run_through(target - 1)
            self._now_ns = target

    def _run_through(self, t_ns: int) -> None:
        """Run every instant up to and including ``t_ns``."""
        runtime = self._runtime
        if runtime is None:
            raise ConfigError("the bench is stopped: call bench.start(...) again")
        runtime.run(t_ns * 1e-9)

    def _next_event_ns(self) -> int:
        """The next instant at which anything happens (a node's deadline, a wire delivery)."""
        assert self._runtime is not None
        due = min(round(node.next_deadline() * 1e9) for node in self._runtime.nodes)
        if self._wire is not None:
            event = self._wire.next_event_ns()
            if event is not None:
                due = min(due, event)
        return due

    def set_setpoint(self, metres: float, mode: str | None = None) -> None:
        """The tester's setpoint and mode (a LevelSetpoint.Mode name: STOP, AUTO, OPEN_LOOP,
        RESET; None: the mode it sends now) from ``now`` on: sent at once, then every cycle."""
        tester = self._require().tester
        if mode is None:
            mode = tester.mode
        if self._realtime is not None:
            # The runner steps the tester at its next deadline, in its own thread.
            tester.command(metres, mode, None)
        else:
            tester.command(metres, mode, self._now_ns * 1e-9)

    def send(self, message: str, **signals: float | str) -> None:
        """Send one ``message`` frame as the tester, at ``now``: signals by name (choices by
        name or number), the rest 0 (or the nearest value of their DBC range), with the
        E2E counter and CRC where the message has them (its own alive counter)."""
        msg = self._message(message, "bench.send")
        codec = self._codecs.get(msg.name)
        if codec is None:
            codec = self._codecs[msg.name] = pump_dbc.FrameCodec(self.db, msg.name)
        values: dict[str, float] = {}
        for sig in msg.signals:
            if codec.protected and sig.name in ("Crc", "Counter"):
                continue
            low, high = codec.limits[sig.name]
            values[sig.name] = min(max(0.0, low), high)
        for name, value in signals.items():
            sig = self._signal_of(msg, name, "bench.send")
            if codec.protected and name in ("Crc", "Counter"):
                raise ConfigError(f"bench.send: {msg.name}.{name} is set by the E2E codec")
            values[name] = self._raw_choice(msg, sig, value, "bench.send") if isinstance(
                value, str) else value
        try:
            data = codec.encode(values)
        except EncodeError as err:  # a value outside the DBC range
            raise ConfigError(f"bench.send: {err}") from None
        frame = can.Message(arbitration_id=msg.frame_id, is_extended_id=False, data=data)
        tester = self._require().tester
        if self._realtime is not None:
            frame.timestamp = time.time()
            self._realtime.buses[1].send(frame)  # the tester's bus, from the test's thread
        else:
            tester.post(frame, self._now_ns * 1e-9)

    # -- reading the bus -------------------------------------------------------------------

    def _message(self, name: str, where: str) -> Message:
        return message_named(self.db, name, where)

    @staticmethod
    def _signal_of(msg: Message, name: str, where: str) -> Signal:
        return signal_named(msg, name, where)

    def _resolve(self, qualified: str, where: str) -> tuple[Message, Signal]:
        return qualified_signal(self.db, qualified, where)

    @staticmethod
    def _raw_choice(msg: Message, sig: Signal, name: str, where: str) -> int:
        choices = {str(v): int(k) for k, v in (sig.choices or {}).items()}
        if name not in choices:
            if not choices:
                raise ConfigError(f"{where}: {msg.name}.{sig.name} has no value table: give a "
                                  f"number, not {name!r}")
            raise ConfigError(f"{where}: {msg.name}.{sig.name} has no value {name!r} (one of "
                              f"{', '.join(choices)})")
        return choices[name]

    @staticmethod
    def _named(sig: Signal, value: float) -> float | str:
        """A decoded value, as its choice name where the DBC names it."""
        if sig.choices and float(value).is_integer() and int(value) in sig.choices:
            return str(sig.choices[int(value)])
        return value

    def _decode(self, msg: Message, t: float, data: bytes) -> Frame:
        raw: dict[str, float] = msg.decode(data, decode_choices=False)  # type: ignore[assignment]
        return Frame(t, msg.name, {s.name: self._named(s, raw[s.name]) for s in msg.signals})

    def signal(self, name: str) -> float | str | None:
        """The latest value of ``"Message.Signal"`` on the bus (a choice name where the DBC
        has a value table), or None before the first frame."""
        msg, sig = self._resolve(name, "bench.signal")
        n = self._frames.count(msg.frame_id)
        if not n:
            return None
        t, data = self._frames.get(msg.frame_id, n - 1)
        return self._decode(msg, t[0], data[0])[sig.name]

    def series(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t, values)`` of ``"Message.Signal"``, every frame so far, as numpy arrays
        (choices as numbers): t in s of bus time."""
        msg, sig = self._resolve(name, "bench.series")
        t, data = self._frames.get(msg.frame_id)
        return np.asarray(t, dtype=float), signal_column(msg, sig.name, data)

    def frames(self, message: str) -> list[Frame]:
        """Every ``message`` frame so far, decoded."""
        msg = self._message(message, "bench.frames")
        t, data = self._frames.get(msg.frame_id)
        return [self._decode(msg, ti, di) for ti, di in zip(t, data)]

    @property
    def state(self) -> str | None:
        """The ECU's state (``INIT``, ``RUN``, ``DEGRADED``, ``FAILSAFE``) from the last
        EcuStatus frame, or None before the first."""
        value = self.signal("EcuStatus.State")
        return None if value is None else str(value)

    def expect(self, message: str, within: float = 1.0,
               **signals: float | str | Callable[[Any], bool]) -> Frame:
        """Run until a ``message`` frame with these signal values arrives (from ``now`` to
        ``now + within`` s, both included) and return it; else an ``AssertionError`` saying
        what came last. Values: numbers (within half a DBC step; float signals to 1e-6
        relative), choice names, or functions of the value that return true."""
        self._require()
        msg = self._message(message, "bench.expect")
        if not (isinstance(within, (int, float)) and not isinstance(within, bool)
                and math.isfinite(within) and within >= 0):
            raise ConfigError(f"bench.expect: within must be a finite number of seconds >= 0, "
                              f"got {within!r}")
        checks = []
        for name, want in signals.items():
            sig = self._signal_of(msg, name, "bench.expect")
            if isinstance(want, str):
                self._raw_choice(msg, sig, want, "bench.expect")  # a name the DBC has
            checks.append((sig, want))
        seen = self._frames.count(msg.frame_id)
        start = self.now
        last: Frame | None = None
        if self._realtime is not None:
            deadline = time.monotonic() + within
            while True:
                found, last, seen = self._match(msg, checks, seen, last)
                if found is not None:
                    return found
                if time.monotonic() > deadline:
                    break
                time.sleep(0.002)
            end = self.now
        else:
            end_ns = self._now_ns + round(within * 1e9)
            while True:
                t_ns = self._next_event_ns()
                if t_ns > end_ns:
                    self._now_ns = t_ns  # nothing happens before it: the next instant due
                    break
                self._run_through(t_ns)
                self._now_ns = t_ns + 1
                found, last, seen = self._match(msg, checks, seen, last)
                if found is not None:
                    self._now_ns = self._next_event_ns()  # the next instant due
                    return found
            end = end_ns * 1e-9
        want_text = ", ".join(f"{s.name} {self._describe(w)}" for s, w in checks) or "any signals"
        if last is None:
            seen_text = f"no {msg.name} frame came at all"
        else:
            shown = {s.name: last[s.name] for s, _ in checks} or last.signals
            seen_text = f"the last {msg.name} frame, at t = {last.t:.6g} s, had " + ", ".join(
                f"{k} = {v!r}" for k, v in shown.items())
        raise AssertionError(f"bench.expect: no {msg.name} frame with {want_text} from t = "
                             f"{start:.6g} s to {end:.6g} s: {seen_text}")

    def _match(self, msg: Message, checks: list[tuple[Signal, Any]], seen: int,
               last: Frame | None) -> tuple[Frame | None, Frame | None, int]:
        """The first new frame of ``msg`` that passes ``checks``; the last one looked at;
        how many frames of it have been looked at."""
        t, data = self._frames.get(msg.frame_id, seen)  # only the new ones: no copy of all
        for i in range(len(t)):
            last = frame = self._decode(msg, t[i], data[i])
            if all(self._passes(sig, frame[sig.name], want) for sig, want in checks):
                return frame, last, seen + i + 1
        return None, last, seen + len(t)

    @staticmethod
    def _passes(sig: Signal, value: float | str, want: Any) -> bool:
        if callable(want):
            return bool(want(value))
        if isinstance(want, str):
            return value == want
        if isinstance(value, str):  # a named value, compared by its number
            value = next(int(k) for k, v in (sig.choices or {}).items() if str(v) == value)
        if sig.is_float:
            return math.isclose(value, want, rel_tol=1e-6, abs_tol=1e-12)
        return abs(value - want) <= abs(float(sig.scale)) / 2

    @staticmethod
    def _describe(want: Any) -> str:
        if callable(want):
            return f"passing {getattr(want, '__name__', 'the check')}"
        return f"= {want!r}"

    # -- measuring -------------------------------------------------------------------------

    def metrics(self) -> StepMetrics:
        """``hilbench.metrics.step_metrics`` of the last setpoint change, from the plant's true
        level (the probe) up to now. Advance long enough for the final value to be the
        settled one: step_metrics takes the last sample as the final value."""
        nodes = self._require()
        t_step = nodes.tester.command_time_s
        if t_step is None:
            raise ConfigError("bench.metrics: no setpoint change has gone out yet: call "
                              "bench.set_setpoint(...) and bench.advance(...) first")
        t, h = nodes.truth.series()
        if self._realtime is not None:  # plant time to tester time: each runner has its zero
            plant, tester = self._realtime.runners[1], self._realtime.runners[0]
            assert plant.wall0_s is not None and tester.wall0_s is not None
            t = t + (plant.wall0_s - tester.wall0_s)
        try:
            return step_metrics(t, h, t_step=t_step)
        except ValueError as err:
            raise ConfigError(f"bench.metrics: {err}: advance past the step first") from None

    def __repr__(self) -> str:
        if self._nodes is None:
            return f"<Bench {self.directory} (not started)>"
        mode = "real time" if self._realtime is not None else "virtual time"
        return f"<Bench {self.log.name} {mode} t={self.now:.6g} s state={self.state}>"
