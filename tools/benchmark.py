"""Benchmark of the bench harness against a bare loop of the same library work.

Run from the project root::

    .venv/bin/python tools/benchmark.py            # 5 repetitions, medians
    .venv/bin/python tools/benchmark.py --quick    # 1 repetition (smoke run)
    .venv/bin/python tools/benchmark.py --json bench.json

Everything runs in this one process, on one thread, so every rate is *per core*. Each
configuration is measured ``--repeat`` times (the repetitions are interleaved, so slow
drift of the machine hits every row alike) and the MEDIAN is printed.

What the rows are
-----------------
``harness``
    The paper suite: the six runs of ``paper_scenarios`` (open loop and five controllers,
    sensors at the ECU period, 0.5 s + 10 s simulated each) at an ECU period of 1 ms and
    10 ms, run one after the other through ``run_scenario``, logs to a temporary
    directory. Only the ``run_scenario`` calls are timed; they include loading the DBC
    (about 2-3 ms a run), building the nodes, opening the buses and writing the log.
``bare``
    A loop written here that does, per ECU cycle, only what the libraries must do for the
    frame set the harness carries: ``pump_dbc.FrameCodec`` encodes (E2E counter and CRC
    included) of TankLevel, PumpSpeed and MotorVoltage every cycle, EcuStatus, EcuPidTerms1
    and EcuPidTerms2 every 10 ms and LevelSetpoint every 100 ms; each frame is a
    ``can.Message`` sent on the bus of its sender and received with ``recv(0)`` by the three
    other buses of the channel (tester, plant, ecu, listener: as in the harness); each frame
    is decoded once, by the node that uses it (ECU: TankLevel, PumpSpeed, LevelSetpoint;
    plant: MotorVoltage; tester: EcuStatus and the two PID-term frames) with
    ``codec.decode``, after a ``pump_dbc.E2EReceiver`` check for the protected ones
    (MotorVoltage, TankLevel, PumpSpeed); one 3x3 ``phi @ x + gamma * u`` per cycle plus
    one per 1 ms truth sample; the listener bus feeds every frame to a ``can.Logger``
    writing a candump ``.log``. It carries exactly the harness's frames (same counts), runs
    six times the simulated time of one paper run and, like ``run_scenario``, loads the DBC
    inside the timing of each run. (The harness does a little more work than this: its bus
    tap keeps every frame's id and the level payloads, and decodes the level series once
    after the run for the bus-level metrics; that is counted as harness overhead.)
``minimal``
    For scale: two frames per cycle (TankLevel plant -> ECU, MotorVoltage ECU -> plant),
    each FrameCodec-encoded, sent, received by the one other bus and decoded; one matrix
    step; no E2E check, no logging. The DBC is loaded once, untimed (a 10 ms run of this
    loop lasts only a few times as long as loading the DBC).

Each row is measured on python-can's ``virtual`` interface and on hilbench's own
``hilbench`` interface (``hilbench.vbus``, the default of a Scenario).

How to read it
--------------
``sim s/wall s`` is simulated seconds per wall-clock second: 100 means 100x faster than
real time on one core. ``frames/s`` is frames carried per wall second (for the harness: the
sum of ``RunResult.frames``, i.e. frames seen by the listener bus). ``sim s/CPU s`` is the
same over this thread's CPU time: if it is well above the wall figure, something else was
using the core (the wall figures are then pessimistic). ``overhead`` is
``bare_rate / harness_rate - 1`` on the medians, for the same interface and period: what the
harness costs on top of the library work it cannot avoid. The targets (>= 100x real time at
10 ms, >= 10x at 1 ms, overhead < 30 %) are printed with PASS/MISS; the script exits 0
whatever the verdict: it is a benchmark, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import can
import numpy as np
from cantools.database.can import Database

import pump_dbc
from hilbench.dbc import load_dbc
from hilbench.paper import paper_scenarios
from hilbench.scenario import INTERFACES, Scenario, run_scenario, slug
from hilbench.settings import PRESETS
from nodekit.cli import positive_int, positive_seconds
from plant_sim.model import PumpTankModel

PERIODS_S = (0.001, 0.01)  #: ECU periods measured
TRUTH_PERIOD_S = 0.001  #: the harness's probe of the true level (Scenario.probe_period_s)
STATUS_PERIOD_S = 0.010  #: EcuStatus / EcuPidTerms1 / EcuPidTerms2 (DBC cycle time)
SETPOINT_PERIOD_S = 0.100  #: LevelSetpoint (DBC cycle time)
BARE_CHANNEL = "benchmark-bare"  #: the bare loops' channel, apart from the harness's vcan0

#: Real-time factor targets per ECU period, and the overhead target (%).
RATE_TARGETS = {0.010: 100.0, 0.001: 10.0}
OVERHEAD_TARGET_PCT = 30.0

KINDS = ("harness", "bare", "minimal")


# -- measurements --------------------------------------------------------------------------


@dataclass
class Sample:
    """One timed suite: wall seconds, this thread's CPU seconds, simulated seconds, frames."""

    wall_s: float
    cpu_s: float
    sim_s: float
    frames: int

    @property
    def rate(self) -> float:
        return self.sim_s / self.wall_s

    @property
    def cpu_rate(self) -> float:
        return self.sim_s / self.cpu_s

    @property
    def fps(self) -> float:
        return self.frames / self.wall_s


@dataclass
class Row:
    """A configuration and its samples over the repetitions."""

    kind: str
    interface: str
    period_s: float
    samples: list[Sample] = field(default_factory=list)

    @property
    def key(self) -> tuple[str, str, float]:
        return (self.kind, self.interface, self.period_s)

    def median(self, attr: str) -> float:
        return statistics.median(getattr(s, attr) for s in self.samples)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "interface": self.interface,
            "ecu_period_s": self.period_s,
            "median": {
                "sim_s_per_wall_s": self.median("rate"),
                "sim_s_per_cpu_s": self.median("cpu_rate"),
                "frames_per_s": self.median("fps"),
                "wall_s": self.median("wall_s"),
                "cpu_s": self.median("cpu_s"),
                "sim_s": self.median("sim_s"),
                "frames": self.median("frames"),
            },
            "samples": [
                asdict(s) | {"sim_s_per_wall_s": s.rate, "sim_s_per_cpu_s": s.cpu_rate}
                for s in self.samples
            ],
        }


def bus_kwargs(interface: str, channel: str) -> dict[str, Any]:
    """What ``run_scenario`` passes to ``can.Bus`` (see ``hilbench.scenario``)."""
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if interface == "virtual":
        kwargs.update(preserve_timestamps=True, receive_own_messages=False)
    return kwargs


class _Stopwatch:
    """Adds up wall time (``perf_counter``) and this thread's CPU time over timed blocks."""

    def __init__(self) -> None:
        self.wall_s = 0.0
        self.cpu_s = 0.0

    def __enter__(self) -> _Stopwatch:
        self._cpu0 = time.thread_time()
        self._wall0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.wall_s += time.perf_counter() - self._wall0
        self.cpu_s += time.thread_time() - self._cpu0


def _paper_base(period_s: float, duration_s: float, interface: str) -> Scenario:
    """The paper preset at ``period_s`` (phase 0), ``duration_s`` after the step."""
    return Scenario().with_settings(
        [
            *PRESETS["paper"],
            ("ecu.period_s", period_s),
            ("run.duration_s", duration_s),
            ("run.interface", interface),
        ]
    )


def harness_suite(interface: str, period_s: float, duration_s: float, log_dir: Path) -> Sample:
    """The six paper runs through ``run_scenario``; only those calls are timed."""
    watch = _Stopwatch()
    sim = 0.0
    frames = 0
    for scenario in paper_scenarios(_paper_base(period_s, duration_s, interface)):
        log = log_dir / f"harness-{interface}-{slug(scenario.name)}.log"
        with watch:
            result = run_scenario(scenario, log)
        sim += result.runtime.end_s
        frames += sum(result.frames.values())
    return Sample(watch.wall_s, watch.cpu_s, sim, frames)


def _cycles(sim_s: float, period_s: float) -> int:
    """Control cycles in ``[0, sim_s]``, both ends included, as the runtime steps them."""
    return round(sim_s / period_s) + 1


def _every(period_s: float, ecu_period_s: float) -> int:
    """A frame of ``period_s`` goes out every this many ECU cycles (at least every cycle)."""
    return max(1, round(period_s / ecu_period_s))


def _bare_receive(
    db: Database, codec: dict[str, pump_dbc.FrameCodec]
) -> Callable[[can.BusABC, frozenset[int]], list[tuple[int, dict]]]:
    """The receiving side of a bare run: ``receive(bus, wanted)`` drains ``bus`` and
    returns ``(frame id, values)`` of the ``wanted`` frames, each decoded once by its
    ``codec``, the protected ones (TankLevel, PumpSpeed, MotorVoltage) E2E-checked first by
    a receiver of their own, as their DBC receiver does; frames that fail it are dropped."""
    level_rx = pump_dbc.E2EReceiver(pump_dbc.FrameCodec(db, "TankLevel"))
    speed_rx = pump_dbc.E2EReceiver(pump_dbc.FrameCodec(db, "PumpSpeed"))
    volt_rx = pump_dbc.E2EReceiver(pump_dbc.FrameCodec(db, "MotorVoltage"))
    decoders = {c.frame_id: c.decode for c in codec.values()}
    checked = {r.codec.frame_id: r for r in (level_rx, speed_rx, volt_rx)}

    def receive(bus: can.BusABC, wanted: frozenset[int]) -> list[tuple[int, dict]]:
        """Drain ``bus``; E2E-check and decode the frames its node receives."""
        values = []
        while (msg := bus.recv(0.0)) is not None:
            frame_id = msg.arbitration_id
            if frame_id not in wanted:
                continue
            rx = checked.get(frame_id)
            if rx is not None and not rx.check(msg.data).accepted:
                continue
            values.append((frame_id, decoders[frame_id](msg.data)))
        return values

    return receive


def bare_run(
    interface: str, period_s: float, sim_s: float, log_path: Path, db: Database | None = None
) -> int:
    """One bare-library run of ``sim_s`` simulated seconds; returns the frames carried.

    Loads the DBC itself (as ``run_scenario`` does) unless ``db`` is given.
    """
    db = load_dbc() if db is None else db
    codec = {
        m.name: pump_dbc.FrameCodec(db, m.name, key=pump_dbc.secoc.VIRTUAL_TIME_KEY)
        for m in db.messages
    }
    level_c, speed_c, volt_c = codec["TankLevel"], codec["PumpSpeed"], codec["MotorVoltage"]
    status_c, terms1_c, terms2_c = codec["EcuStatus"], codec["EcuPidTerms1"], codec["EcuPidTerms2"]
    setp_c = codec["LevelSetpoint"]
    # The receiving side: each frame decoded once by its DBC receiver, E2E-checked if protected.
    receive = _bare_receive(db, codec)
    level_id, speed_id, volt_id = level_c.frame_id, speed_c.frame_id, volt_c.frame_id
    setp_id, status_id = setp_c.frame_id, status_c.frame_id
    terms1_id, terms2_id = terms1_c.frame_id, terms2_c.frame_id

    model = PumpTankModel()
    phi, gamma = model.step_matrices(period_s)
    phi_t, gamma_t = model.step_matrices(TRUTH_PERIOD_S)
    truth_per_cycle = _every(period_s, TRUTH_PERIOD_S) if period_s >= TRUTH_PERIOD_S else 1
    status_every = _every(STATUS_PERIOD_S, period_s)
    setp_every = _every(SETPOINT_PERIOD_S, period_s)
    x = np.zeros(3)
    u = 0.0
    level = 0.0
    setpoint = 1.0
    frames = 0

    kwargs = bus_kwargs(interface, BARE_CHANNEL)
    logger = can.Logger(str(log_path))
    buses: list[can.BusABC] = []
    try:
        tester, plant, ecu, listen = (can.Bus(**kwargs) for _ in range(4))
        buses += [tester, plant, ecu, listen]
        Message = can.Message
        on_log = logger.on_message_received

        tester_rx = frozenset((status_id, terms1_id, terms2_id))
        plant_rx = frozenset((volt_id,))
        ecu_rx = frozenset((level_id, speed_id, setp_id))

        for k in range(_cycles(sim_s, period_s)):
            now = k * period_s
            # tester: EcuStatus and the PID terms in; LevelSetpoint out every 100 ms
            receive(tester, tester_rx)
            if k % setp_every == 0:
                tester.send(
                    Message(
                        timestamp=now,
                        arbitration_id=setp_id,
                        is_extended_id=False,
                        data=setp_c.encode({"Setpoint": setpoint, "Mode": 1}),
                    )
                )
                frames += 1
            # plant: MotorVoltage in; truth samples and one hold step; level and speed out
            for frame_id, values in receive(plant, plant_rx):
                if frame_id == volt_id:
                    u = values["Voltage"]
            for _ in range(truth_per_cycle):
                x = phi_t @ x + gamma_t * u
            x = phi @ x + gamma * u
            plant.send(
                Message(
                    timestamp=now,
                    arbitration_id=level_id,
                    is_extended_id=False,
                    data=level_c.encode({"Level": float(x[2])}),
                )
            )
            plant.send(
                Message(
                    timestamp=now,
                    arbitration_id=speed_id,
                    is_extended_id=False,
                    data=speed_c.encode({"Speed": float(x[1])}),
                )
            )
            frames += 2
            # ecu: level, speed, setpoint in; MotorVoltage out; status every 10 ms
            for frame_id, values in receive(ecu, ecu_rx):
                if frame_id == level_id:
                    level = values["Level"]
                elif frame_id == setp_id:
                    setpoint = values["Setpoint"]
            error = setpoint - level
            u = 10.0 * error
            ecu.send(
                Message(
                    timestamp=now,
                    arbitration_id=volt_id,
                    is_extended_id=False,
                    data=volt_c.encode({"Voltage": u}),
                )
            )
            frames += 1
            if k % status_every == 0:
                status = {
                    "State": 1,
                    "FaultNoLevel": 0,
                    "FaultRxCrc": 0,
                    "FaultRxCounter": 0,
                    "FaultRxAuth": 0,
                    "FaultRxFreshness": 0,
                    "OutputLimited": 0,
                    "Mode": 1,
                    "RxErrorCount": 0,
                    "FaultLevelTimeout": 0,
                    "FaultLevelRange": 0,
                    "FaultLevelStuck": 0,
                    "FaultHighHigh": 0,
                    "FaultSetpointTimeout": 0,
                    "FaultSetpointRange": 0,
                    "FaultRxLength": 0,
                    "FaultLevelModel": 0,
                    "FaultSpeedTimeout": 0,
                    "ResetNeeded": 0,
                    "ControlError": error,
                }
                ecu.send(
                    Message(
                        timestamp=now,
                        arbitration_id=status_id,
                        is_extended_id=False,
                        data=status_c.encode(status),
                    )
                )
                ecu.send(
                    Message(
                        timestamp=now,
                        arbitration_id=terms1_id,
                        is_extended_id=False,
                        data=terms1_c.encode({"PTerm": u, "ITerm": 0.0}),
                    )
                )
                ecu.send(
                    Message(
                        timestamp=now,
                        arbitration_id=terms2_id,
                        is_extended_id=False,
                        data=terms2_c.encode({"DTerm": 0.0, "Demand": u}),
                    )
                )
                frames += 3
            # listener: every frame to the log
            while (msg := listen.recv(0.0)) is not None:
                on_log(msg)
    finally:
        for bus in buses:
            bus.shutdown()
        logger.stop()
    return frames


def minimal_run(
    interface: str, period_s: float, sim_s: float, log_path: Path, db: Database | None = None
) -> int:
    """Two frames per cycle through two buses, one matrix step, no E2E check, no log."""
    del log_path  # no logging
    db = load_dbc() if db is None else db
    level_c = pump_dbc.FrameCodec(db, "TankLevel")
    volt_c = pump_dbc.FrameCodec(db, "MotorVoltage")
    level_dec = pump_dbc.FrameCodec(db, "TankLevel").decode
    volt_dec = pump_dbc.FrameCodec(db, "MotorVoltage").decode
    level_id, volt_id = level_c.frame_id, volt_c.frame_id
    phi, gamma = PumpTankModel().step_matrices(period_s)
    x = np.zeros(3)
    u = 0.0
    n = _cycles(sim_s, period_s)
    kwargs = bus_kwargs(interface, BARE_CHANNEL)
    plant = can.Bus(**kwargs)
    try:
        ecu = can.Bus(**kwargs)
        try:
            Message = can.Message
            for k in range(n):
                now = k * period_s
                plant.send(
                    Message(
                        timestamp=now,
                        arbitration_id=level_id,
                        is_extended_id=False,
                        data=level_c.encode({"Level": float(x[2])}),
                    )
                )
                level = level_dec(ecu.recv(0.0).data)["Level"]
                ecu.send(
                    Message(
                        timestamp=now,
                        arbitration_id=volt_id,
                        is_extended_id=False,
                        data=volt_c.encode({"Voltage": 10.0 * (1.0 - level)}),
                    )
                )
                u = volt_dec(plant.recv(0.0).data)["Voltage"]
                x = phi @ x + gamma * u
        finally:
            ecu.shutdown()
    finally:
        plant.shutdown()
    return 2 * n


def loop_suite(
    run: Callable[..., int],
    interface: str,
    period_s: float,
    sim_s: float,
    log_dir: Path,
    *,
    time_dbc_load: bool,
) -> Sample:
    """Six runs of a loop, each ``sim_s`` simulated seconds; only the runs are timed.

    ``time_dbc_load``: each run loads the DBC inside the timing, as ``run_scenario`` does;
    otherwise the DBC is loaded once, untimed.
    """
    runs = len(paper_scenarios())
    db = None if time_dbc_load else load_dbc()
    watch = _Stopwatch()
    frames = 0
    for i in range(runs):
        log = log_dir / f"{run.__name__}-{interface}-{i}.log"
        with watch:
            frames += run(interface, period_s, sim_s, log, db)
    return Sample(watch.wall_s, watch.cpu_s, runs * sim_s, frames)


def measure(kind: str, interface: str, period_s: float, duration_s: float, log_dir: Path) -> Sample:
    if kind == "harness":
        return harness_suite(interface, period_s, duration_s, log_dir)
    sim_s = paper_scenarios()[0].run.step_at_s + duration_s
    if kind == "bare":
        return loop_suite(bare_run, interface, period_s, sim_s, log_dir, time_dbc_load=True)
    return loop_suite(minimal_run, interface, period_s, sim_s, log_dir, time_dbc_load=False)


def warm_up(log_dir: Path) -> None:
    """Short untimed runs of everything, so imports and first-call costs are not timed."""
    for interface in INTERFACES:
        scenario = paper_scenarios(_paper_base(0.001, 0.2, interface))[4]
        run_scenario(scenario.with_settings([("run.step_at_s", 0.05)]), log_dir / "warmup.log")
        bare_run(interface, 0.001, 0.2, log_dir / "warmup-bare.log")
        minimal_run(interface, 0.001, 0.2, log_dir / "warmup-min.log")


def run_all(repeat: int, duration_s: float, progress: Callable[[str], None]) -> list[Row]:
    rows = [Row(kind, iface, p) for kind in KINDS for iface in INTERFACES for p in PERIODS_S]
    with tempfile.TemporaryDirectory(prefix="hilbench-benchmark-") as tmp:
        log_dir = Path(tmp)
        progress("warming up")
        warm_up(log_dir)
        for r in range(repeat):
            progress(f"repetition {r + 1}/{repeat}")
            for row in rows:  # interleaved: every repetition measures every row
                row.samples.append(
                    measure(row.kind, row.interface, row.period_s, duration_s, log_dir)
                )
    return rows


def dbc_load_ms(n: int = 20) -> float:
    """Median wall time of ``load_dbc()`` (each ``run_scenario`` pays it once)."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        load_dbc()
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


# -- the machine -----------------------------------------------------------------------------


def cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine_info() -> dict[str, Any]:
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "cores_usable": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "python-can": _version("python-can"),
        "cantools": _version("cantools"),
        "numpy": _version("numpy"),
    }


# -- the report ------------------------------------------------------------------------------


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:g} ms"


def overheads(rows: Sequence[Row]) -> dict[tuple[str, float], float]:
    """(interface, period) -> harness overhead over the bare loop, %, on the medians."""
    by_key = {row.key: row for row in rows}
    return {
        (iface, p): (
            by_key[("bare", iface, p)].median("rate") / by_key[("harness", iface, p)].median("rate")
            - 1.0
        )
        * 100.0
        for iface in INTERFACES
        for p in PERIODS_S
    }


def verdicts(rows: Sequence[Row]) -> list[dict[str, Any]]:
    """Each target, its measured value and PASS/MISS."""
    by_key = {row.key: row for row in rows}
    out = []
    for iface in INTERFACES:
        for p in sorted(PERIODS_S, reverse=True):
            rate = by_key[("harness", iface, p)].median("rate")
            goal = RATE_TARGETS[p]
            out.append(
                {
                    "target": f"harness {iface}, ECU {_ms(p)}: >= {goal:g}x real time per core",
                    "value": rate,
                    "unit": "x",
                    "goal": goal,
                    "pass": rate >= goal,
                }
            )
    for (iface, p), pct in overheads(rows).items():
        out.append(
            {
                "target": f"overhead {iface}, ECU {_ms(p)}: < {OVERHEAD_TARGET_PCT:g} %",
                "value": pct,
                "unit": "%",
                "goal": OVERHEAD_TARGET_PCT,
                "pass": pct < OVERHEAD_TARGET_PCT,
            }
        )
    return out


def report(rows: Sequence[Row], machine: dict[str, Any], settings: dict[str, Any]) -> str:
    lines = [
        "hilbench benchmark",
        f"machine: {machine['cpu']}, {machine['cores']} cores "
        f"({machine['cores_usable']} usable); python {machine['python']}, "
        f"python-can {machine['python-can']}, cantools {machine['cantools']}, "
        f"numpy {machine['numpy']}",
        f"suite: 6 paper runs x {settings['sim_s_per_run']:g} s simulated, sequential, one "
        f"thread; median of {settings['repeat']} repetition(s); harness timing includes "
        f"load_dbc ({settings['dbc_load_ms']:.2f} ms a run), node set-up and log writing",
        "",
        f"{'row':9}{'interface':10}{'ECU':>7}{'sim s/wall s':>14}{'frames/s':>12}"
        f"{'wall s':>9}{'frames':>9}{'overhead':>10}{'sim s/CPU s':>13}",
    ]
    over = overheads(rows)
    for row in rows:
        pct = over.get((row.interface, row.period_s)) if row.kind == "harness" else None
        lines.append(
            f"{row.kind:9}{row.interface:10}{_ms(row.period_s):>7}"
            f"{row.median('rate'):>14.1f}{row.median('fps'):>12.0f}"
            f"{row.median('wall_s'):>9.3f}{row.median('frames'):>9.0f}"
            + (f"{pct:>9.1f}%" if pct is not None else f"{'':>10}")
            + f"{row.median('cpu_rate'):>13.1f}"
        )
    wall = sum(s.wall_s for row in rows for s in row.samples)
    cpu = sum(s.cpu_s for row in rows for s in row.samples)
    lines += [
        "",
        "overhead = bare rate / harness rate - 1 (medians, same interface and period)",
        "sim s/CPU s uses this thread's CPU time: well above sim s/wall s means the "
        "machine was busy",
        f"timed wall {wall:.1f} s, CPU {cpu:.1f} s ({100 * cpu / wall:.0f} % of a core)",
        "",
        f"{'target':58}{'measured':>10}  verdict",
    ]
    for v in verdicts(rows):
        value = f"{v['value']:.1f}{'x' if v['unit'] == 'x' else ' %'}"
        lines.append(f"{v['target']:58}{value:>10}  {'PASS' if v['pass'] else 'MISS'}")
    return "\n".join(lines)


def to_json(rows: Sequence[Row], machine: dict[str, Any], settings: dict[str, Any]) -> dict:
    return {
        "machine": machine,
        "settings": settings,
        "rows": [row.to_dict() for row in rows],
        "overhead_pct": [
            {"interface": iface, "ecu_period_s": p, "value": pct}
            for (iface, p), pct in overheads(rows).items()
        ],
        "targets": verdicts(rows),
    }


# -- the command line ------------------------------------------------------------------------


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="tools/benchmark.py",
        description="Harness throughput (paper suite, 1 ms and 10 ms ECU periods, hilbench and "
        "virtual interfaces) against a bare python-can/cantools loop of the same frames, "
        "per core, median of the repetitions. See the module docstring for how to read it.",
    )
    parser.add_argument(
        "--repeat",
        type=positive_int,
        default=5,
        metavar="N",
        help="repetitions of every row; the median is reported (default 5)",
    )
    parser.add_argument(
        "--quick", action="store_true", help="one repetition (a smoke run); overrides --repeat"
    )
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="FILE",
        help="also write the numbers (medians and every sample) to FILE",
    )
    parser.add_argument(
        "--duration",
        type=positive_seconds,
        default=10.0,
        metavar="S",
        help="simulated seconds after the step per run (default 10, the paper's)",
    )
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    repeat = 1 if args.quick else args.repeat
    machine = machine_info()
    step_at_s = paper_scenarios()[0].run.step_at_s

    def progress(text: str) -> None:
        print(f"[benchmark] {text}", file=sys.stderr, flush=True)

    rows = run_all(repeat, args.duration, progress)
    settings = {
        "repeat": repeat,
        "periods_s": list(PERIODS_S),
        "sim_s_per_run": step_at_s + args.duration,
        "runs_per_suite": len(paper_scenarios()),
        "truth_period_s": TRUTH_PERIOD_S,
        "dbc_load_ms": dbc_load_ms(),
        "statistic": "median",
    }
    print(report(rows, machine, settings))
    if args.json is not None:
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(to_json(rows, machine, settings), indent=2) + "\n")
            print(f"json: {args.json}")
        except OSError as err:
            print(f"[benchmark] cannot write {args.json}: {err}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
