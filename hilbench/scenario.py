"""One bench run in virtual time: tester, plant and ECU on a python-can bus, recorded.

``Scenario`` says what to run; ``run_scenario`` builds the three nodes, steps them in virtual
time, records every frame to a log (``hilbench.recorder``: candump text by default, or the
format of the log's suffix, its stamps on the wall clock with ``log.start``), and returns a
``RunResult`` with the step metrics of the plant's true level (what the paper plots) and of
the level as it was seen on the bus.
"""

from __future__ import annotations

import math
import os
import re
import time
from array import array
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import can
import numpy as np

from firmware_sim import PumpEcu
from nodekit import BusSpec, open_bus
from plant_sim import PlantNode
from plant_sim.config import plant_kwargs
from pump_dbc import secoc

from .bounds import RunSize, check_run
from .errors import BusOpenError, ConfigError
from .faults import FaultPlan
from .interrupt import deferred
from .metrics import (
    PAPER_CRITERIA,
    StepMetrics,
    last_per_instant,
    step_metrics,
    step_metrics_of_blocks,
)
from .recorder import Recorder
from .runtime import Node, RuntimeStats, VirtualRuntime
from .settings import INTERFACES, MIN_PERIOD_S, Scenario, scenario_database, start_unix_s
from .tester import Tester
from .wire import Wire

__all__ = [
    "INTERFACES",
    "MIN_PERIOD_S",
    "BenchNodes",
    "LevelTimes",
    "RunResult",
    "Scenario",
    "bench_key",
    "build_nodes",
    "check_scenario",
    "collect_result",
    "log_start_s",
    "open_bus_factory",
    "run_scenario",
    "scenario_database",
    "slug",
]


def slug(name: str) -> str:
    """A file name from a run name: ``"PID 12/15/3"`` -> ``"pid-12-15-3"``."""
    return re.sub(r"[^a-z0-9.]+", "-", name.lower()).strip("-")


@dataclass
class RunResult:
    """What one run measured. Series are numpy arrays (seconds after the step)."""

    scenario: Scenario
    step_time_s: float
    bench: StepMetrics  #: from the plant's true level
    bus: StepMetrics  #: from the level frames on the bus
    meets_criteria: bool
    frames: dict[str, int]  #: frames on the bus per message name
    ecu: dict[str, Any]
    plant: dict[str, Any]
    runtime: RuntimeStats | None  #: virtual time: what the runtime did
    log: Path
    level_m: np.ndarray = field(repr=False)  #: the true level from the step (at ``t``)
    bus_t: np.ndarray = field(repr=False)
    bus_level_m: np.ndarray = field(repr=False)
    timing: dict[str, Any] = field(default_factory=dict)  #: real time: jitter, latency, ...
    wire: dict[str, Any] | None = None  #: with a wire model: load, lost frames, waits
    #: with faults: per fault what it did (``hilbench.faults.FaultPlan.report``), and the
    #: runtime's send errors
    faults: dict[str, Any] | None = None
    #: ``level_times(lo, hi)``: ``t[lo:hi]``, built on request (a long run's times are not
    #: kept beside its levels)
    level_times: LevelTimes | None = field(default=None, repr=False)
    #: The log's stamps: ``virtual`` (t from 0) or ``wall-clock`` (epoch seconds)
    log_time_base: str = "virtual"
    #: with ``wall-clock``: the run's time 0 on the wall clock, epoch seconds (virtual time
    #: with ``log.start``: exactly; real time: the node runners' time 0)
    log_start_unix_s: float | None = None

    def log_info(self) -> dict[str, Any]:
        """The log's format and time base, for the run's JSON (``log_info``)."""
        return {
            "format": self.log.suffix.lower().removeprefix(".") or None,
            "time_base": self.log_time_base,
            "start_unix_s": self.log_start_unix_s,
        }

    @cached_property
    def t(self) -> np.ndarray:
        """Seconds after the step of each ``level_m`` sample."""
        assert self.level_times is not None, "a RunResult is built by collect_result"
        return self.level_times(0, self.level_m.size)


@dataclass(frozen=True, eq=False)
class LevelTimes:
    """``times(lo, hi)``: the times, less ``t_step``, of the probe samples ``first + lo`` to
    ``first + hi - 1`` (the same floats ``_Truth.series`` gives, less ``t_step``); or, with
    ``given``, those of ``given`` (a level that came from the bus). Computed on each call:
    a run of hours keeps its levels, not their times beside them. Picklable, as a
    ``RunResult`` from another process must be."""

    period_ns: int = 0
    first: int = 0
    t_step: float = 0.0
    given: np.ndarray | None = None

    def __call__(self, lo: int, hi: int) -> np.ndarray:
        if self.given is not None:
            return self.given[lo:hi]
        ns = np.arange(self.first + lo, self.first + hi)
        ns *= self.period_ns  # in place: the same products as ``series``' ``arange * period``
        t = ns * 1e-9
        t -= self.t_step
        return t


class _Truth:
    """The plant probe: keeps the true level, 8 bytes a sample in one growing ``array``
    (no object per batch: a run of hours holds its samples and nothing else).

    With ``spill`` (a file path), each batch goes to that file instead, as float64, and is
    read back (and the file removed) at the end: a real-time run of any length then holds
    no samples in memory."""

    def __init__(self, period_s: float, spill: Path | None = None) -> None:
        self.period_ns = round(period_s * 1e9)
        self._done = np.empty(0)  #: the samples ``series`` handed out, never changed again
        self._h = array("d")  #: the samples since
        self._spill = spill
        self._file = open(spill, "wb") if spill is not None else None  # noqa: SIM115

    def __call__(self, first_s: float, rows: np.ndarray) -> None:
        h = rows[:, 2].tobytes()
        if self._file is not None:
            self._file.write(h)
        else:
            self._h.frombytes(h)

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, h): the probe's batches have no gaps, so the n-th sample is at n periods."""
        h = self.samples()
        return np.arange(h.size) * self.period_ns * 1e-9, h

    def samples(self) -> np.ndarray:
        """The true level at every probe instant so far (``series`` without the times)."""
        if self._file is not None and self._spill is not None:
            self._file.close()
            h = np.fromfile(self._spill, dtype=np.float64)
            self._spill.unlink()
            self._file, self._done = None, h
        if len(self._h):
            # No copy: the array's buffer becomes the numpy array's, and later samples go to
            # a new array (a buffer numpy holds cannot grow).
            new = np.frombuffer(self._h, dtype=np.float64)
            self._done = new if self._done.size == 0 else np.concatenate((self._done, new))
            self._h = array("d")
        return self._done

    def after_step(self, t_step: float) -> tuple[np.ndarray, LevelTimes]:
        """``(h, times)``: the samples at or after ``t_step``, and their times less
        ``t_step`` (``LevelTimes``: built when asked for, so a run of hours holds its
        samples, not their times as well)."""
        h = self.samples()
        p = self.period_ns
        k = max(0, int(t_step * 1e9) // p - 1)
        while k < h.size and np.int64(k) * p * 1e-9 < t_step:
            k += 1
        return h[k:], LevelTimes(period_ns=p, first=k, t_step=t_step)

    def close(self) -> None:
        """Remove a spill file not yet read (a run that was interrupted); idempotent."""
        if self._file is not None and self._spill is not None:
            self._file.close()
            self._spill.unlink(missing_ok=True)
            self._file = None


def open_bench_bus(spec: BusSpec) -> can.BusABC:
    """``nodekit.open_bus`` with the harness's error: a ``BusOpenError`` naming the bus."""
    try:
        return open_bus(spec)
    except can.CanInitializationError as err:
        raise BusOpenError(str(err)) from err


def open_bus_factory(scenario: Scenario) -> Any:
    options: dict[str, Any] = {}
    if scenario.run.interface == "virtual":
        # python-can's virtual bus stamps frames with time.time() unless told not to.
        options.update(preserve_timestamps=True, receive_own_messages=False)
    spec = BusSpec(scenario.run.interface, scenario.run.channel, options)
    return lambda: open_bench_bus(spec)


@dataclass
class BenchNodes:
    """The three nodes of a scenario, built from it, and the probe on the plant's truth."""

    db: Any
    scenario: Scenario  #: resolved: every derived rule applied (``Scenario.resolved``)
    truth: _Truth
    tester: Tester
    plant: PlantNode
    ecu: PumpEcu
    #: builds the ECU afresh, as ``ecu`` was built: how a crashed ECU restarts
    make_ecu: Any = None

    def in_order(self) -> list[Node]:
        """Sensors before the controller that reads them: see hilbench.runtime."""
        return [self.tester, self.plant, self.ecu]


def bench_key(scenario: Scenario, *, realtime: bool, generate: bool = True) -> bytes:
    """The SecOC key tester and ECU share in a run of ``scenario``: ``ecu.key_file``'s if it
    is set; else in virtual time the public ``VIRTUAL_TIME_KEY`` (deterministic logs), in
    real time ``$HILBENCH_SECOC_KEY``'s, else (``generate``) a random key for this run only.
    A ``ConfigError`` naming the file or the variable if a key is unusable or missing."""
    try:
        if scenario.ecu.key_file is not None:
            return secoc.read_key_file(scenario.ecu.key_file)
        if not realtime:
            return secoc.VIRTUAL_TIME_KEY
        key = secoc.key_from_environment()
    except secoc.SecOCKeyError as err:
        raise ConfigError(str(err)) from None
    if key is not None:
        return key
    if not generate:
        who, their = (
            ("the external ECU (run.external_ecu)", "it was")
            if scenario.run.external_ecu
            else ("the running nodes", "they were")
        )
        raise ConfigError(
            f"no SecOC key for {who}: give ecu.key_file (--key-file FILE) or "
            f"${secoc.KEY_ENV}, the key {their} started with"
        )
    return os.urandom(secoc.KEY_BYTES)


def build_nodes(
    scenario: Scenario, *, truth_spill: Path | None = None, key: bytes | None = None
) -> BenchNodes:
    """Load the DBC and build tester, plant and ECU as ``scenario`` says (its derived rules
    applied: ``Scenario.resolved``). ``truth_spill``: a file for the plant's true level
    while the run lasts (see ``_Truth``). ``key``: the SecOC key tester and ECU share
    (default: ``bench_key`` in virtual time)."""
    db = scenario_database(scenario)
    s = scenario.resolved(db)
    if key is None:
        key = bench_key(s, realtime=False)
    tester = Tester(
        db,
        step_at_s=s.run.step_at_s,
        setpoint_before_m=s.run.setpoint_before_m,
        setpoint_after_m=s.run.setpoint_m,
        mode="OPEN_LOOP" if s.run.open_loop else "AUTO",
        key=key,
    )
    truth = _Truth(s.run.probe_period_s, truth_spill)
    try:
        plant = PlantNode(
            db,
            params=s.plant,
            probe_period_s=s.run.probe_period_s,
            probe=truth,
            **plant_kwargs(s.sensors, s.tank, s.actuator, s.ecu.period_s),
        )
        ecu = PumpEcu(db, s.ecu, key=key)
    except ValueError as err:
        truth.series()  # closes and removes a spill file
        raise ConfigError(str(err)) from err
    built = [ecu]

    def make_ecu() -> PumpEcu:
        """The ECU after a restart: RAM lost, the command freshness kept (non-volatile)."""
        fresh = PumpEcu(db, s.ecu, key=key)
        fresh.command_freshness = built[-1].command_freshness
        built.append(fresh)
        return fresh

    return BenchNodes(db, s, truth, tester, plant, ecu, make_ecu=make_ecu)


def check_scenario(scenario: Scenario) -> RunSize:
    """Refuse, before anything runs, a run of ``scenario`` over its bounds
    (``hilbench.bounds.check_run``: ``run.max_frames``, two level frames after the step);
    its estimated size otherwise. Builds the nodes to read their schedules."""
    nodes = build_nodes(scenario)
    nodes.truth.close()
    return check_run(nodes)


def log_start_s(scenario: Scenario) -> float | None:
    """``log.start`` as epoch seconds (``now``: this clock, to the whole second at or
    before it); None for virtual-time stamps. Read here, in the harness: the nodes run on
    virtual time whatever the log says."""
    start = scenario.log.start
    if start is None:
        return None
    if start == "now":
        return float(math.floor(time.time()))
    return start_unix_s(start)


def run_scenario(scenario: Scenario, log_path: str | Path) -> RunResult:
    """Run ``scenario`` in virtual time, writing its log to ``log_path`` (the format its
    suffix names; with ``log.start`` a frame at t is stamped start + t); a run over its
    bounds (``check_scenario``) is refused before it starts."""
    if scenario.run.external_ecu:
        raise ConfigError(
            "run.external_ecu (--external-ecu): an ECU on a bus runs against the clock; "
            "virtual time runs the bench's own: add --realtime, or leave it out"
        )
    nodes = build_nodes(scenario)
    try:
        check_run(nodes)
    except ConfigError:
        nodes.truth.close()
        raise
    tester = nodes.tester
    end_s = scenario.run.step_at_s + scenario.run.duration_s
    start = log_start_s(scenario)
    recorder = Recorder(log_path, nodes.db.get_message_by_name("TankLevel"), offset_s=start or 0.0)
    wire = Wire(scenario.wire) if scenario.wire is not None else None
    plan = None
    runtime: VirtualRuntime | None = None
    try:
        if scenario.faults:
            try:
                plan = FaultPlan(
                    scenario.faults,
                    nodes.db,
                    step_time=lambda: tester.step_time_s,
                    factories={"ecu": nodes.make_ecu},
                )
                plan.check(nodes.in_order())
            except ValueError as err:
                raise ConfigError(f"faults: {err}") from None
        with (
            VirtualRuntime(
                nodes.in_order(), open_bus_factory(scenario), [recorder], wire=wire, faults=plan
            ) as runtime,
            deferred(),
        ):
            stats = runtime.run(end_s)
            # The step may have waited for the ECU; keep the promised time after it.
            if tester.step_time_s is not None and tester.step_time_s > scenario.run.step_at_s:
                stats = runtime.run(tester.step_time_s + scenario.run.duration_s)
            if plan is not None:  # a restarted ECU is a new node: report the one running now
                nodes.ecu = plan.node_of(runtime.nodes[2])
    except KeyboardInterrupt as err:
        # Ctrl-C or SIGTERM: say what the log holds (it is complete: see hilbench.interrupt).
        recorder.stop()
        frames = sum(recorder.counts().values())
        now = runtime.now if runtime is not None else 0.0
        if recorder.path != Path(os.devnull):  # a log nobody keeps holds nothing to name
            err.args = (f"{recorder.path} holds the {frames} frames sent before t = {now:.6f} s",)
        raise
    finally:
        recorder.stop()
    if tester.step_time_s is None:
        why = ""
        if wire is not None and wire.stats.offered_load(stats.end_s) > 1:
            why = (
                f": the bus is overloaded (the frames offered need "
                f"{100 * wire.stats.offered_load(stats.end_s):.0f} % of it), so the ECU's "
                "status frames, the lowest priority, never got through"
            )
        raise ConfigError(
            f"{scenario.label}: the ECU never reached RUN, so no step was applied{why}"
        )
    result = collect_result(
        nodes.scenario, nodes, recorder, t_step=tester.step_time_s, runtime=stats
    )
    if start is not None:
        result.log_time_base, result.log_start_unix_s = "wall-clock", start
    if wire is not None:
        result.wire = wire.stats.to_dict(stats.end_s)
    if plan is not None:
        plan.freeze_counts(nodes.plant.frozen_samples)
        result.faults = {"send_errors": stats.send_errors, "faults": plan.report()}
    return result


def collect_result(
    scenario: Scenario,
    nodes: BenchNodes,
    recorder: Recorder,
    *,
    t_step: float,
    runtime: RuntimeStats | None = None,
    bus_offset_s: float = 0.0,
    timing: dict[str, Any] | None = None,
) -> RunResult:
    """Metrics and counters of a finished run. Times are on the plant's time base; the
    recorder's timestamps are moved onto it by subtracting ``bus_offset_s``.

    Where the plant ran in another process its true level could not be probed: the level
    as the bus carried it stands in (``timing["bench_from"] == "bus"``)."""
    bus_t, bus_h = recorder.level_series()
    bus_t = bus_t - bus_offset_s
    bus_t, bus_h = last_per_instant(bus_t, bus_h)
    bus_keep = bus_t >= t_step
    bus_rel, bus_level = bus_t[bus_keep] - t_step, bus_h[bus_keep]
    if nodes.truth.samples().size:
        # From the step on, a block at a time: the figures of ``step_metrics(t, h,
        # t_step=t_step)`` on the whole series, without its times in memory.
        h, times = nodes.truth.after_step(t_step)
        bench = step_metrics_of_blocks(h.size, lambda lo, hi: (times(lo, hi), h[lo:hi]), t0=0.0)
    else:
        h, times = bus_level, LevelTimes(given=bus_rel)
        timing = {**(timing or {}), "bench_from": "bus"}
        bench = step_metrics(bus_rel, bus_level, t_step=0.0)
    bus = step_metrics(bus_t, bus_h, t_step=t_step)
    names = {m.frame_id: m.name for m in nodes.db.messages}
    return RunResult(
        scenario=scenario,
        step_time_s=t_step,
        bench=bench,
        bus=bus,
        meets_criteria=PAPER_CRITERIA.met(bench, scenario.run.setpoint_m),
        frames={names.get(i, f"0x{i:X}"): n for i, n in sorted(recorder.counts().items())},
        ecu=_counters(nodes.ecu.counters),
        plant=_counters(nodes.plant.counters),
        runtime=runtime,
        log=recorder.path,
        level_m=h,
        level_times=times,
        bus_t=bus_rel,
        bus_level_m=bus_level,
        timing=timing or {},
    )


def _counters(counters: Any) -> dict[str, Any]:
    return asdict(counters)
