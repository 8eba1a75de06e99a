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

An ECU elsewhere (``start(realtime=True, bus=SPEC, external_ecu=True)``): a real ECU or
another process on a shared bus (``socketcan:can0``, ``remote:ws://...``) is the ECU under
test; the bench runs the plant and the tester, so one test body runs against either ECU.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import fields, replace
from itertools import count
from pathlib import Path
from typing import Any, Self

import can
import numpy as np
from cantools.database.can import Database, Message

import pump_dbc

from .bench_drivers import STOPPED, RealTimeDriver, VirtualDriver
from .bench_frames import Expectation, Frame, FrameLog, encode_frame
from .dbc import message_named, qualified_signal
from .errors import BusOpenError, ConfigError
from .faults import Fault, parse_fault
from .metrics import StepMetrics, step_metrics
from .realtime import freshness_state_path, load_freshness, safe_scenario, save_freshness
from .recorder import Recorder
from .scenario import BenchNodes, Scenario, bench_key, build_nodes, slug
from .settings import PRESETS, RENAMED
from .tester import Tester

__all__ = ["PAPER_TIMING", "Bench", "Frame"]

#: The paper's timing (``bench.start(settings=PAPER_TIMING)``, the ``paper`` preset): ECU
#: and sensors every 1 ms, the task at the sample, where Table I's PID controllers meet the
#: criteria (at the DBC's 10 ms they overshoot 5-9 %).
PAPER_TIMING: dict[str, Any] = dict(PRESETS["paper"])
#: Settings the test drives itself, through ``set_setpoint`` and ``advance``.
_DRIVEN = ("run.step_at_s", "run.setpoint_m", "run.duration_s")
_channels = count(1)  # each bench its own virtual-time channel: benches never hear each other


def _check_sections(sections: dict[str, Any]) -> None:
    """``bench.start``'s keywords are whole sections of a Scenario; an old flat field says
    its new path."""
    names = [f.name for f in fields(Scenario)]
    for key in sections:
        if key in RENAMED:
            raise ConfigError(
                f"bench.start: {key}= is now the setting {RENAMED[key]!r}: "
                f"bench.start(settings={{{RENAMED[key]!r}: ...}})"
            )
        if key not in names:
            raise ConfigError(
                f"bench.start: no scenario section {key!r} (sections: {', '.join(names)})"
            )


def _check_seconds(value: object, rule: str) -> None:
    """A ``ConfigError`` ("``rule`` >= 0, got ...") unless ``value`` is a finite number >= 0."""
    if not (
        isinstance(value, (int, float))
        and not isinstance(value, bool)
        and math.isfinite(value)
        and value >= 0
    ):
        raise ConfigError(f"{rule} >= 0, got {value!r}")


def _bench_scenario(
    scenario: Scenario | None,
    realtime: bool,
    sections: dict[str, Any],
    settings: Mapping[str, Any] | Iterable[tuple[str, Any]],
    external_ecu: bool = False,
) -> Scenario:
    """The scenario ``bench.start`` runs (see there), or a ``ConfigError`` saying why not."""
    if scenario is None:
        scenario = Scenario(name="bench")
    elif not isinstance(scenario, Scenario):
        raise ConfigError(f"bench.start: expected a hilbench Scenario, got {scenario!r}")
    _check_sections(sections)
    pairs = list(settings.items() if isinstance(settings, Mapping) else settings)
    driven = [p for p, _ in pairs if p in _DRIVEN]
    if driven:
        raise ConfigError(
            f"bench.start: {driven[0]} is the test's to drive: call "
            "bench.set_setpoint(...) and bench.advance(...)"
        )
    if external_ecu:
        pairs.append(("run.external_ecu", True))
    try:
        scenario = replace(scenario, **sections).with_settings(pairs)
    except (TypeError, ValueError, ConfigError) as err:
        raise ConfigError(f"bench.start: {err}") from None
    if scenario.run.external_ecu and not realtime:
        raise ConfigError(
            "bench.start: an external ECU runs against the clock: "
            "bench.start(realtime=True, bus=..., external_ecu=True)"
        )
    if realtime and scenario.faults:
        raise ConfigError("bench.start: faults are virtual time only (hilbench.faults)")
    if realtime and scenario.wire is not None:
        raise ConfigError(
            "bench.start: a wire model in real time needs a gateway: use "
            "`hilbench run --realtime` with the wire options"
        )
    return scenario


def _bench_nodes(scenario: Scenario, realtime: bool) -> tuple[Scenario, BenchNodes]:
    """The nodes of a bench run: those ``build_nodes`` makes, the tester without a scheduled
    step (the test drives the setpoint); in virtual time on a channel of its own (hilbench's
    bus is per process, by name)."""
    if not realtime:
        scenario = scenario.with_settings([("run.channel", f"hilbench-bench-{next(_channels)}")])
    # An external ECU was started with a key of its own: the bench must be given it.
    key = bench_key(scenario, realtime=realtime, generate=not scenario.run.external_ecu)
    nodes = build_nodes(scenario, key=key)
    nodes.tester = Tester(
        nodes.db,
        step_at_s=None,
        setpoint_before_m=scenario.run.setpoint_before_m,
        setpoint_after_m=scenario.run.setpoint_m,
        mode="OPEN_LOOP" if scenario.run.open_loop else "AUTO",
        key=key,
    )
    return scenario, nodes


def _last_step_metrics(nodes: BenchNodes, offset_s: float) -> StepMetrics:
    """Step metrics of the last setpoint change from the plant's true level; ``offset_s``
    moves plant time onto the tester's (real time: each runner has its own zero)."""
    t_step = nodes.tester.command_time_s
    if t_step is None:
        raise ConfigError(
            "bench.metrics: no setpoint change has gone out yet: call "
            "bench.set_setpoint(...) and bench.advance(...) first"
        )
    t, h = nodes.truth.series()
    try:
        return step_metrics(t + offset_s, h, t_step=t_step)
    except ValueError as err:
        raise ConfigError(f"bench.metrics: {err}: advance past the step first") from None


class Bench:
    """A bench under a test's control. ``directory``: where the candump logs go (one per
    ``start``). See the module docstring for time, values and real time."""

    def __init__(self, directory: str | Path) -> None:
        self.directory = Path(directory)
        self._nodes: BenchNodes | None = None
        self._virtual: VirtualDriver | None = None
        self._realtime: RealTimeDriver | None = None
        self._recorder: Recorder | None = None
        self._frames = FrameLog()
        self._codecs: dict[str, pump_dbc.FrameCodec] = {}
        self._now_ns = 0
        self._runs = 0
        self._freshness_file: Path | None = None
        self.scenario: Scenario | None = None

    # -- starting and stopping -------------------------------------------------------------

    def start(
        self,
        scenario: Scenario | None = None,
        /,
        *,
        realtime: bool = False,
        bus: str = "virtual:hilbench-bench",
        settings: Mapping[str, Any] | Iterable[tuple[str, Any]] = (),
        unsafe_ideal_ecu: bool = False,
        external_ecu: bool = False,
        **sections: Any,
    ) -> Self:
        """Build the nodes and start at t = 0, the setpoint at ``run.setpoint_before_m``
        (0 m) in AUTO (OPEN_LOOP with ``run.open_loop``). ``scenario`` (default: the
        model's, the paper's PID 12/15/3 at the DBC's 10 ms) is taken as it is, its
        ``run.step_at_s``, ``run.setpoint_m`` and ``run.duration_s`` unused: the test drives
        them. ``sections``: whole sections to replace (``ecu=EcuConfig(kp=9)``); ``settings``:
        dotted paths (``{"ecu.kp": 9, "ecu.period_s": 0.001}``; ``PAPER_TIMING``), applied
        last. Starting again stops the run before (its log stays) and begins a new one at
        t = 0. In real time the ECU is safe by default, as ``hilbench run --realtime``'s
        (``hilbench.realtime.safe_scenario``: its output limits, tank and high-high left
        unset are 0..24 V, 3 m, 1.9 m); ``unsafe_ideal_ecu=True`` keeps the ideal ECU.

        ``external_ecu=True`` (the setting ``run.external_ecu``; real time only): the ECU
        under test is not built here but is already on ``bus`` (a real ECU, another
        process): the bench runs the plant and the tester, and returns once the ECU's first
        EcuStatus frame has come (a ``BusOpenError`` naming the bus if none comes within
        ``run.ecu_wait_s``, 5 s). Its settings are its own (of ``ecu``, only ``key_file``
        applies: the key it was started with, else ``$HILBENCH_SECOC_KEY``), and
        ``bench.ecu`` has nothing to show: read it from the bus (``bench.state``,
        ``bench.signal``). The command freshness goes on from the last bench's on the
        same key (``hilbench.realtime.freshness_state_path``): the ECU refuses older ones."""
        scenario = _bench_scenario(scenario, realtime, sections, settings, external_ecu)
        external = scenario.run.external_ecu
        if external and unsafe_ideal_ecu:
            raise ConfigError(
                "bench.start: unsafe_ideal_ecu with an external ECU: its settings are its own "
                "(start it with python -m firmware_sim --unsafe-ideal-ecu)"
            )
        if realtime and not unsafe_ideal_ecu and not external:
            scenario = safe_scenario(scenario)
        self.stop()
        scenario, nodes = _bench_nodes(scenario, realtime)
        self._runs += 1
        name = slug(scenario.label) or "bench"
        log = self.directory / (f"{name}.log" if self._runs == 1 else f"{name}-{self._runs}.log")
        self.scenario = scenario
        self._nodes = nodes
        self._frames = FrameLog()
        self._codecs = {}
        self._now_ns = 0
        self._recorder = Recorder(log, nodes.db.get_message_by_name("TankLevel"))
        listeners = [self._recorder, self._frames]
        try:
            if external:
                key = nodes.tester.setpoint_codec.key
                assert key is not None  # LevelSetpoint is authenticated: the tester has one
                self._freshness_file = freshness_state_path(key)
                nodes.tester.setpoint_codec.resume(load_freshness(self._freshness_file))
            if realtime:
                self._realtime = RealTimeDriver(nodes, bus, listeners, external_ecu=external)
                self._frames.offset_s = self._realtime.wall0_s
                if external:
                    self._wait_for_ecu(bus, scenario.run.ecu_wait_s)
            else:
                self._virtual = VirtualDriver(nodes, scenario, listeners, scenario.faults)
        except BaseException:
            self.stop()
            raise
        return self

    def _wait_for_ecu(self, bus: str, wait_s: float) -> None:
        """Until the external ECU's first EcuStatus frame; a ``BusOpenError`` naming the bus
        and the frame after ``wait_s`` of the wall clock without one."""
        assert self._realtime is not None
        status = self.db.get_message_by_name("EcuStatus")
        if self._realtime.poll(wait_s, lambda: self._frames.latest(status)) is None:
            raise BusOpenError(
                f"bench.start: no ECU on {bus}: no EcuStatus frame in {wait_s:g} s "
                "(run.ecu_wait_s): start the ECU on that bus first"
            )

    def inject(self, spec: str | Fault) -> None:
        """Add a fault (a ``hilbench.faults`` spec, e.g. ``"drop:TankLevel@2-"``) before time
        has started. A running bench cannot take one: ``FaultPlan`` wraps the nodes when the
        runtime is built, and rebuilding it mid-run would lose the faults' state (delayed
        frames, a node that is down): give it to ``start(faults=[...])`` with its window."""
        self._require()
        if self._realtime is not None:
            raise ConfigError("bench.inject: faults are virtual time only")
        virtual = self._virtual
        if virtual is None or virtual.runtime is None:
            raise ConfigError(STOPPED)
        if virtual.runtime.stats.events:
            raise ConfigError(
                f"bench.inject: the bench has run to t = {self.now:g} s; a fault cannot be added "
                "to a running bench: give it to bench.start(faults=[...]) with a window, "
                "e.g. 'drop:TankLevel@2-'"
            )
        try:
            fault = spec if isinstance(spec, Fault) else parse_fault(spec)
        except ValueError as err:
            raise ConfigError(f"bench.inject: {err}") from None
        virtual.add_fault(fault)

    def stop(self) -> None:
        """Stop everything (threads, buses) and close the log; idempotent. The fixture calls
        it at the end of every test, passed or failed."""
        errors: list[BaseException] = []
        for close in (self._close_realtime, self._close_virtual, self._close_recorder):
            try:
                close()
            except BaseException as err:
                errors.append(err)
        if self._nodes is not None:
            self._nodes.truth.close()
        if self._freshness_file is not None and self._nodes is not None:
            freshness_file, self._freshness_file = self._freshness_file, None
            try:  # where the next bench on this ECU goes on from
                save_freshness(freshness_file, self._nodes.tester.setpoint_codec.freshness)
            except BaseException as err:
                errors.append(err)
        if errors:
            raise errors[0]

    def _close_realtime(self) -> None:
        if self._realtime is not None:
            realtime, self._realtime = self._realtime, None
            self._now_ns = round(realtime.tester_now() * 1e9)  # where it stopped
            realtime.close()

    def _close_virtual(self) -> None:
        if self._virtual is not None:
            virtual, self._virtual = self._virtual, None
            virtual.close()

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
        if self.scenario is not None and self.scenario.run.external_ecu:
            raise ConfigError(
                "bench.ecu: the ECU is external, its state is its own: read it from the bus "
                "(bench.state, bench.signal('EcuStatus.FaultRxAuth'), bench.frames(...))"
            )
        if self._virtual is not None:
            return self._virtual.ecu()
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
        _check_seconds(seconds, "bench.advance: seconds must be a finite number")
        if self._realtime is not None:
            time.sleep(seconds)
            return
        target = self._now_ns + round(seconds * 1e9)
        if target > self._now_ns:
            self._run_through(target - 1)
            self._now_ns = target

    def _run_through(self, t_ns: int) -> None:
        """Run every instant up to and including ``t_ns``."""
        if self._virtual is None:
            raise ConfigError(STOPPED)
        self._virtual.run_through(t_ns)

    def _next_event_ns(self) -> int:
        """The next instant at which anything happens (a node's deadline, a wire delivery)."""
        assert self._virtual is not None
        return self._virtual.next_event_ns()

    def _run_until(self, end_ns: int, found: Callable[[], Frame | None]) -> Frame | None:
        """Run instant by instant up to ``end_ns`` (inclusive) and stop after the first that
        ``found()`` gives a frame for; ``now`` is then the next instant due."""
        while True:
            t_ns = self._next_event_ns()
            if t_ns > end_ns:
                self._now_ns = t_ns  # nothing happens before it: the next instant due
                return None
            self._run_through(t_ns)
            self._now_ns = t_ns + 1
            frame = found()
            if frame is not None:
                self._now_ns = self._next_event_ns()  # the next instant due
                return frame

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
        E2E counter and CRC where the message has them (its own alive counter); a
        ``LevelSetpoint`` signed as the tester signs its commands (SecOC, the tester's
        freshness). To send a frame the tester would not, use ``send_frame``."""
        msg = self._message(message, "bench.send")
        tester = self._require().tester
        codec = self._codecs.get(msg.name)
        if codec is None:
            # A command goes through the tester's own codec: signed with the bench's key,
            # its freshness and counter the tester's, so the ECU takes it as the tester's.
            own = tester.setpoint_codec
            codec = self._codecs[msg.name] = (
                own if msg.name == own.message.name else pump_dbc.FrameCodec(self.db, msg.name)
            )
        frame = encode_frame(codec, signals, "bench.send")
        if self._realtime is not None:
            frame.timestamp = time.time()
            self._realtime.buses[1].send(frame)  # the tester's bus, from the test's thread
        else:
            tester.post(frame, self._now_ns * 1e-9)

    def send_frame(self, frame: can.Message) -> None:
        """Put ``frame`` on the bus at ``now`` as it is: no counter, CRC or MAC added (a
        foreign node's frame, a forged or a replayed one)."""
        self._require()
        frame = can.Message(
            arbitration_id=frame.arbitration_id,
            is_extended_id=frame.is_extended_id,
            is_remote_frame=frame.is_remote_frame,
            dlc=frame.dlc,
            data=bytearray(frame.data),
        )
        if self._realtime is not None:
            frame.timestamp = time.time()
            self._realtime.buses[1].send(frame)
        else:
            self._require().tester.post(frame, self._now_ns * 1e-9)

    # -- reading the bus -------------------------------------------------------------------

    def _message(self, name: str, where: str) -> Message:
        return message_named(self.db, name, where)

    def signal(self, name: str) -> float | str | None:
        """The latest value of ``"Message.Signal"`` on the bus (a choice name where the DBC
        has a value table), or None before the first frame."""
        msg, sig = qualified_signal(self.db, name, "bench.signal")
        frame = self._frames.latest(msg)
        return None if frame is None else frame[sig.name]

    def series(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t, values)`` of ``"Message.Signal"``, every frame so far, as numpy arrays
        (choices as numbers): t in s of bus time."""
        msg, sig = qualified_signal(self.db, name, "bench.series")
        return self._frames.series(msg, sig.name)

    def payloads(self, message: str) -> list[tuple[float, bytes]]:
        """Every ``message`` frame so far as it was on the bus: (t in s of bus time, its
        bytes), as a node listening on the bus captures them (to replay them, say)."""
        msg = self._message(message, "bench.payloads")
        t, data = self._frames.get(msg.frame_id)
        return list(zip(t, data))

    def frames(self, message: str) -> list[Frame]:
        """Every ``message`` frame so far, decoded."""
        return self._frames.decoded(self._message(message, "bench.frames"))

    @property
    def state(self) -> str | None:
        """The ECU's state (``INIT``, ``RUN``, ``DEGRADED``, ``FAILSAFE``) from the last
        EcuStatus frame, or None before the first."""
        value = self.signal("EcuStatus.State")
        return None if value is None else str(value)

    def expect(
        self, message: str, within: float = 1.0, **signals: float | str | Callable[[Any], bool]
    ) -> Frame:
        """Run until a ``message`` frame with these signal values arrives (from ``now`` to
        ``now + within`` s, both included) and return it; else an ``AssertionError`` saying
        what came last. Values: numbers (within half a DBC step; float signals to 1e-6
        relative), choice names, or functions of the value that return true."""
        self._require()
        msg = self._message(message, "bench.expect")
        _check_seconds(within, "bench.expect: within must be a finite number of seconds")
        wanted = Expectation(self._frames, msg, signals, "bench.expect")
        start = self.now
        if self._realtime is not None:
            found = self._realtime.poll(within, wanted.poll)
            end = self.now
        else:
            end_ns = self._now_ns + round(within * 1e9)
            found = self._run_until(end_ns, wanted.poll)
            end = end_ns * 1e-9
        if found is not None:
            return found
        raise wanted.failure("bench.expect", start, end)

    # -- measuring -------------------------------------------------------------------------

    def metrics(self) -> StepMetrics:
        """``hilbench.metrics.step_metrics`` of the last setpoint change, from the plant's true
        level (the probe) up to now. Advance long enough for the final value to be the
        settled one: step_metrics takes the last sample as the final value."""
        offset_s = 0.0 if self._realtime is None else self._realtime.plant_to_tester_s()
        return _last_step_metrics(self._require(), offset_s)

    def __repr__(self) -> str:
        if self._nodes is None:
            return f"<Bench {self.directory} (not started)>"
        mode = "real time" if self._realtime is not None else "virtual time"
        return f"<Bench {self.log.name} {mode} t={self.now:.6g} s state={self.state}>"
