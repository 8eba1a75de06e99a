"""The fault matrix: the paper's closed-loop controllers under every fault, measured from the log.

One definition, shared by ``hilbench fault-matrix`` (``hilbench/commands/fault_matrix.py``:
the Markdown table, and with ``--json`` the cells for ``hilbench report --fault-matrix``),
``tools/fault_matrix.py`` (the same table) and ``tests/test_fault_matrix.py`` (asserts
every cell). Each ``Case`` names the faults (the
grammar of ``hilbench.faults``), the state the ECU must reach and the kind of measurement;
``run_cell`` runs one controller under one case and measures, from the candump log decoded
with cantools (``EcuStatus.State``, ``MotorVoltage.Voltage``), the first instant after the
fault's start at which the expected state is reported (with 0 V where it must be 0 V). The
deadlines come from the ECU the run builds (``hilbench.scenario.build_nodes``: its level
and setpoint timeouts, recovery frames, stuck time, period), never from copied numbers.

Setting (``BASE``): a 10 ms ECU period with the task 1 ms after the sample, a 0..24 V supply
and ECU limits (the stuck monitor is armed at 12 V), a 3 m tank with high-high at 1.9 m, the
ECU's model check at 0.2 m, and a pump driver that switches off 50 ms after its last good
command. High-high at 1.9 m is measured, not guessed: after a trip the motor runs down and
the level still rises, by up to 0.86 m (PI 10/10 stepped to 1.8 m; ``python
tools/tank_high_high.py``), and the highest level of a normal run is 1.83 m (PI 10/10 behind
a 25 ms wire; ``python tools/failsafe_normal_runs.py``). "Overflow" is the plant's true
level (``RunResult.level_m``) above the tank height (the plant itself has no top here, so
an overflow shows as a level above it rather than being cut off).
"""

from __future__ import annotations

import json
import math
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pump_dbc
from firmware_sim import EcuState

from .faults import parse_fault
from .logs import scan_log
from .paper import PAPER_CASES, PaperCase
from .scenario import RunResult, Scenario, build_nodes, run_scenario

__all__ = [
    "BASE",
    "CASES",
    "REACTION",
    "REALTIME_KEYS",
    "RECOVERY",
    "CONTROLLERS",
    "Case",
    "Cell",
    "RealtimeCell",
    "Thresholds",
    "markdown_table",
    "matrix_dict",
    "write_matrix_json",
    "realtime_cases",
    "run_cell",
    "run_cell_realtime",
    "run_matrix",
    "thresholds",
]

#: The paper's five closed-loop controllers (Table I).
CONTROLLERS: tuple[PaperCase, ...] = tuple(c for c in PAPER_CASES if not c.open_loop)

TANK_HEIGHT_M = 3.0
#: What every cell shares; a case changes the setpoint, the duration and the faults.
#: (The ECU's model check, calibrated with the plant, is armed at ``MODEL_TOLERANCE_M``.)
BASE: dict[str, Any] = {
    "ecu.period_s": 0.01,
    "ecu.phase_s": 0.001,
    "actuator.supply_v": (0.0, 24.0),
    "ecu.limits_v": (0.0, 24.0),
    "ecu.monitors.tank_height_m": TANK_HEIGHT_M,
    "ecu.monitors.high_high_m": 1.9,
    "actuator.timeout_s": 0.05,
}
MODEL_TOLERANCE_M = 0.2

_EPS = 1e-9
#: How far the ECU's tank model may be from the true level in a run without faults, m: the
#: bound the model case's deadline allows for (``tools/failsafe_normal_runs.py`` measures at
#: most 8 mm without sensor noise).
MODEL_ERROR_M = 0.02


@dataclass(frozen=True)
class Case:
    """One fault of the matrix. Times in seconds after the step."""

    key: str  #: short name (the test's id)
    kind: str  #: what is measured: see ``run_cell``
    expected: str  #: the reaction, for the table
    faults: tuple[str, ...] = ()
    start_s: float = 0.1  #: when the fault starts, after the step
    end_s: float | None = 0.6  #: when it ends (None: never)
    duration_s: float = 0.8
    setpoint_m: float = 1.0


def _window(spec: str, case_start: float, case_end: float | None) -> str:
    end = "" if case_end is None else f"{case_end:g}"
    return f"{spec}@step+{case_start:g}-{end}"


def _case(key: str, kind: str, expected: str, spec: str = "", **kw: Any) -> Case:
    start, end = kw.get("start_s", 0.1), kw.get("end_s", 0.6)
    faults = (_window(spec, start, end),) if spec else ()
    return Case(key, kind, expected, faults, **kw)


CASES: tuple[Case, ...] = (
    _case("drop-level", "level_loss", "FAILSAFE, 0 V; RUN after 5 good frames", "drop:TankLevel"),
    _case(
        "counter-level", "level_loss", "FAILSAFE, 0 V; RUN after 5 good frames", "counter:TankLevel"
    ),
    _case("crc-level", "level_loss", "FAILSAFE, 0 V; RUN after 5 good frames", "crc:TankLevel"),
    _case(
        "silence-plant",
        "level_loss",
        "FAILSAFE, 0 V; RUN after 5 good frames once back",
        "silence:plant",
    ),
    _case(
        "freeze-level",
        "model",
        "FAILSAFE latched, 0 V, model_time_s after the level "
        "and the tank model (driven by the tachometer) differ by model_tolerance_m",
        "freeze:TankLevel",
        end_s=None,
        duration_s=4.0,
    ),
    _case(
        "drop-setpoint",
        "setpoint_loss",
        "DEGRADED (last setpoint held); RUN after 5 good frames",
        "drop:LevelSetpoint",
        end_s=0.95,
        duration_s=1.6,
    ),
    # The tester's step itself is the bad setpoint: each of its frames (the step, then every
    # 100 ms) is refused. Refused frames do not refresh the setpoint deadline, so 500 ms
    # after the last good one (0.1 s before the step) the ECU would go DEGRADED: the run
    # ends before that.
    _case(
        "setpoint-above-high-high",
        "setpoint_range",
        "refused, counted, RUN (old setpoint)",
        start_s=0.0,
        end_s=None,
        duration_s=0.35,
        setpoint_m=2.0,
    ),
    _case(
        "setpoint-outside-tank",
        "setpoint_range",
        "refused, counted, RUN (old setpoint)",
        start_s=0.0,
        end_s=None,
        duration_s=0.35,
        setpoint_m=3.5,
    ),
    _case(
        "high-high",
        "high_high",
        "FAILSAFE latched, 0 V, at the first level >= high-high (step to 1.8 m)",
        start_s=0.0,
        end_s=None,
        duration_s=3.0,
        setpoint_m=1.8,
    ),
    _case(
        "send-error-ecu",
        "ecu_output",
        "none by the ECU (RUN); send errors counted; the "
        "pump driver applies 0 V pump_timeout_s after the last frame",
        "send-error:ecu",
    ),
    _case(
        "silence-ecu",
        "ecu_crash",
        "the pump driver applies 0 V pump_timeout_s after the "
        "last frame; the ECU restarts in INIT, RUN at its first level frame",
        "silence:ecu",
    ),
    _case(
        "crc-voltage",
        "voltage_crc",
        "the plant rejects the frames; the pump driver applies "
        "0 V pump_timeout_s after the last good one; ECU RUN",
        "crc:MotorVoltage",
    ),
)


@dataclass(frozen=True)
class Thresholds:
    """The ECU's resolved thresholds and cycle times, s (from the ECU a run builds)."""

    period_s: float
    status_period_s: float
    level_timeout_s: float
    setpoint_timeout_s: float
    recovery_frames: int
    stuck_time_s: float
    stuck_voltage_v: float | None
    high_high_m: float | None
    model_tolerance_m: float | None  #: None: the model check is off
    model_time_s: float
    level_cycle_s: float
    setpoint_cycle_s: float


def thresholds(scenario: Scenario) -> Thresholds:
    """Read the thresholds from the ECU ``scenario`` builds (not from copied numbers)."""
    nodes = build_nodes(scenario)
    nodes.truth.close()
    ecu = nodes.ecu
    mon = ecu.monitors
    level = pump_dbc.cycle_time_s(nodes.db.get_message_by_name("TankLevel"))
    setpoint = pump_dbc.cycle_time_s(nodes.db.get_message_by_name("LevelSetpoint"))
    assert level is not None and setpoint is not None
    return Thresholds(
        period_s=ecu.period_s,
        status_period_s=ecu.status_period_ns * 1e-9,
        level_timeout_s=mon.level_timeout_ns * 1e-9,
        setpoint_timeout_s=mon.setpoint_timeout_ns * 1e-9,
        recovery_frames=mon.recovery_frames,
        stuck_time_s=mon.stuck_ns * 1e-9,
        stuck_voltage_v=mon.stuck_voltage_v,
        high_high_m=mon.high_high_m,
        model_tolerance_m=mon.model_tolerance_m if mon.model_on else None,
        model_time_s=mon.model_ns * 1e-9,
        level_cycle_s=level,
        setpoint_cycle_s=setpoint,
        # The sensors follow the ECU's 10 ms here, the DBC cycle: the plant sends at it.
    )


@dataclass
class Cell:
    """One controller under one case: what was expected and what the log shows."""

    controller: str
    case: Case
    deadline_s: float | None  #: the reaction must come within this of the fault's start
    reaction_s: float | None  #: measured (None: the expected state was never reported)
    #: ``reaction_s`` is defined: the fault could reach the monitor (False: the stuck
    #: monitor's command never reached its voltage, or the level never reached high-high)
    reachable: bool = True
    recovery_deadline_s: float | None = None  #: after the fault's end
    recovery_s: float | None = None
    peak_m: float = math.nan  #: the plant's true level, max after the step
    #: What the bench reports, and the oracles the test compares it with.
    report: dict[str, Any] = field(default_factory=dict)
    #: The states reported from the fault's start to its end (or the run's end).
    states_in_window: set[int] = field(default_factory=set)
    result: RunResult | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """Reached within the deadline (if reachable), recovered within its deadline."""
        if (
            self.deadline_s is not None
            and self.reachable
            and (self.reaction_s is None or self.reaction_s > self.deadline_s + _EPS)
        ):
            return False
        return self.recovery_deadline_s is None or (
            self.recovery_s is not None and self.recovery_s <= self.recovery_deadline_s + _EPS
        )

    @property
    def overflow(self) -> bool:
        return self.peak_m > TANK_HEIGHT_M

    @property
    def verdict(self) -> str:
        """``pass`` (``ok`` and no overflow), ``fail``, or ``not reachable`` (the fault never
        reached the monitor, and nothing else was expected)."""
        if not self.ok or self.overflow:
            return "fail"
        if not self.reachable:
            return "not reachable"
        return "pass"

    def did(self) -> str:
        """What the ECU did, in one line: the reaction and the recovery against their
        deadlines, and the states it reported in the fault's window."""
        parts = []
        if not self.reachable:
            parts.append("the fault never reached the monitor")
        elif self.deadline_s is not None:
            deadline = self.deadline_s * 1e3
            parts.append(f"reaction {_ms_or_never(self.reaction_s)} (deadline {deadline:.0f} ms)")
        if self.recovery_deadline_s is not None:
            parts.append(
                f"recovery {_ms_or_never(self.recovery_s)} "
                f"(deadline {self.recovery_deadline_s * 1e3:.0f} ms)"
            )
        states = ", ".join(EcuState(s).name for s in sorted(self.states_in_window)) or "none"
        parts.append(f"states in the window: {states}")
        if self.overflow:
            parts.append(f"overflow: {self.peak_m:.3f} m in a {TANK_HEIGHT_M:g} m tank")
        return "; ".join(parts)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (``hilbench fault-matrix --json``): times in s after the fault's start
        (recovery: after its end), ``None`` where there is none."""
        case = self.case
        return {
            "controller": self.controller,
            "fault": case.key,
            "kind": case.kind,
            "verdict": self.verdict,
            "did": self.did(),
            "ok": self.ok,
            "reachable": self.reachable,
            "deadline_s": self.deadline_s,
            "reaction_s": self.reaction_s,
            "recovery_deadline_s": self.recovery_deadline_s,
            "recovery_s": self.recovery_s,
            "peak_m": self.peak_m,
            "overflow": self.overflow,
            "states_in_window": [EcuState(s).name for s in sorted(self.states_in_window)],
            "report": json.loads(json.dumps(self.report, default=str)),
        }


def _ms_or_never(value: float | None) -> str:
    return "never" if value is None else f"{value * 1e3:.0f} ms"


def scenario_for(controller: PaperCase, case: Case) -> Scenario:
    """The run of one cell."""
    return (
        Scenario(name=controller.name)
        .with_settings(
            [
                *BASE.items(),
                ("ecu.kp", controller.kp),
                ("ecu.ki", controller.ki),
                ("ecu.kd", controller.kd),
                ("run.setpoint_m", case.setpoint_m),
                ("run.duration_s", case.duration_s),
                ("faults", tuple(parse_fault(f) for f in case.faults)),
            ]
        )
        .with_model_check(MODEL_TOLERANCE_M)
    )


class _Log:
    """The run's log read back by ``hilbench.logs`` (decoded with the run's DBC, as a
    receiver checks it): status states, voltages, level, per-id times. A frame that fails
    its E2E check keeps its time but has no values."""

    def __init__(self, result: RunResult) -> None:
        db = build_nodes(result.scenario).db  # the DBC the run used
        self.status: list[tuple[float, dict[str, Any]]] = []
        self.voltage: list[tuple[float, float]] = []
        self.level: list[tuple[float, float]] = []
        self.times: dict[str, list[float]] = {m.name: [] for m in db.messages}
        self.failed_e2e: dict[str, int] = {}  #: frames per message that fail the E2E check
        t0 = result.step_time_s
        for frame in scan_log(result.log, db):
            name, values = frame.name, frame.values
            if name is None:
                continue
            t = frame.t - t0
            self.times[name].append(t)
            if values is None:
                self.failed_e2e[name] = self.failed_e2e.get(name, 0) + 1
                continue
            if name == "EcuStatus":
                self.status.append((t, values))
            elif name == "MotorVoltage":
                self.voltage.append((t, values["Voltage"]))
            elif name == "TankLevel":
                self.level.append((t, values["Level"]))
        self._v = dict(self.voltage)

    def first_state(
        self,
        state: EcuState,
        after: float,
        zero_volts: bool = False,
    ) -> float | None:
        """The first status at or after ``after`` reporting ``state`` (and, with
        ``zero_volts``, a 0 V MotorVoltage frame at that instant)."""
        for t, s in self.status:
            if t >= after - _EPS and int(s["State"]) == state:
                if zero_volts and self._v.get(t) != 0.0:
                    continue
                return t
        return None

    def volts_after(self, t: float) -> float | None:
        """The voltage of the first MotorVoltage frame at or after ``t`` (in real time the
        ECU's status and command of one cycle are not stamped at the same instant)."""
        return next((v for tv, v in self.voltage if tv >= t - _EPS), None)

    def states(self, t0: float, t1: float) -> set[int]:
        return {int(s["State"]) for t, s in self.status if t0 - _EPS <= t < t1 - _EPS}

    def count(self, name: str, t0: float, t1: float) -> int:
        return sum(1 for t in self.times[name] if t0 - _EPS <= t < t1 - _EPS)


def run_cell(controller: PaperCase, case: Case, directory: Path) -> Cell:
    """Run one cell and measure it. ``case.kind``:

    - ``level_loss``: FAILSAFE with 0 V within level_timeout + period of the fault's start
      (the last good frame is at most that), RUN within recovery_frames level cycles + one
      period of its end.
    - ``stuck``: FAILSAFE with 0 V within stuck_time + period of the first command >=
      stuck_voltage after the start; unreachable if the command never gets there.
    - ``setpoint_loss``: DEGRADED within setpoint_timeout + period; RUN within
      recovery_frames setpoint cycles + a period of the end.
    - ``setpoint_range``: the next status frame has FaultSetpointRange (within one status
      period), every refused frame counted, RUN throughout.
    - ``high_high``: FAILSAFE with 0 V within one period of the first level frame >=
      high-high; unreachable if no frame gets there.
    - ``model``: FAILSAFE with 0 V within model_time + a level cycle + a period of the
      instant the true level is model_tolerance + ``MODEL_ERROR_M`` away from the frozen
      value; unreachable if it never gets there.
    - ``ecu_output``, ``ecu_crash``, ``voltage_crc``: faults on the ECU's own output; the ECU
      cannot see them. With a pump driver watchdog: the driver's switch-off (the plant's
      ``voltage_timeout_at_s``) within pump_timeout + a period of the start (the last
      good frame is at most a period before it). The report says what else happened.
    """
    scenario = scenario_for(controller, case)
    th = thresholds(scenario)
    result = run_scenario(scenario, directory / f"{case.key}.log")
    log = _Log(result)
    start = case.start_s
    end = case.duration_s if case.end_s is None else case.end_s
    cell = Cell(
        controller.name,
        case,
        None,
        None,
        peak_m=float(result.level_m.max()),
        result=result,
        states_in_window=log.states(start, end),
    )
    cell.report = _report(result)
    kind = case.kind
    if kind == "level_loss":
        cell.deadline_s = th.level_timeout_s + th.period_s
        hit = log.first_state(REACTION[kind], start, zero_volts=True)
        cell.reaction_s = None if hit is None else hit - start
        cell.recovery_deadline_s = th.recovery_frames * th.level_cycle_s + th.period_s
        back = log.first_state(RECOVERY[kind], end)
        cell.recovery_s = None if back is None else back - end
    elif kind == "stuck":
        cell.deadline_s = th.stuck_time_s + th.period_s
        hard = th.stuck_voltage_v
        t_hard = next(
            (t for t, v in log.voltage if t >= start - _EPS and hard is not None and v >= hard),
            None,
        )
        cell.report["hard_at_s"] = t_hard
        _latched_failsafe(cell, log, t_hard)
    elif kind == "model":
        # The ECU compares with its model, which follows the true level to within
        # MODEL_ERROR_M: once the true level is tolerance + that away from the frozen value
        # the residual is above the tolerance at the next level frame, and FAILSAFE follows
        # model_time_s later, at a control cycle.
        assert th.model_tolerance_m is not None, "the model case needs the model check on"
        cell.deadline_s = th.model_time_s + th.level_cycle_s + th.period_s
        frozen = next((h for t, h in log.level if t >= start - _EPS), None)
        t_true = result.t
        moved = (
            None
            if frozen is None
            else next(
                (
                    float(t)
                    for t, h in zip(t_true, result.level_m, strict=True)
                    if t >= start - _EPS and abs(h - frozen) > th.model_tolerance_m + MODEL_ERROR_M
                ),
                None,
            )
        )
        cell.report["moved_at_s"] = moved
        _latched_failsafe(cell, log, moved)
    elif kind == "setpoint_loss":
        cell.deadline_s = th.setpoint_timeout_s + th.period_s
        hit = log.first_state(REACTION[kind], start)
        cell.reaction_s = None if hit is None else hit - start
        cell.recovery_deadline_s = th.recovery_frames * th.setpoint_cycle_s + th.period_s
        back = log.first_state(RECOVERY[kind], end)
        cell.recovery_s = None if back is None else back - end
    elif kind == "setpoint_range":
        cell.deadline_s = th.status_period_s
        hit = next(
            (t for t, s in log.status if t >= start - _EPS and s["FaultSetpointRange"]), None
        )
        cell.reaction_s = None if hit is None else hit - start
        cell.report["setpoint_frames"] = log.count("LevelSetpoint", start, math.inf)
    elif kind == "high_high":
        cell.deadline_s = th.period_s
        hh = th.high_high_m
        t_hh = next((t for t, h in log.level if t >= 0 and hh is not None and h >= hh), None)
        cell.report["high_high_at_s"] = t_hh
        _latched_failsafe(cell, log, t_hh)
    else:  # the ECU's own output: the ECU cannot see it; the pump driver's watchdog can
        pump = scenario.actuator.timeout_s
        offs = cell.report["pump_off_at_s"]
        if pump is not None:  # the last good frame is at most a period before the start
            cell.deadline_s = pump + th.period_s
            hit = next((t for t in offs if t >= start - _EPS), None)
            cell.reaction_s = None if hit is None else hit - start
        for name in ("MotorVoltage", "EcuStatus"):
            cell.report[f"{name}_in_window"] = log.count(name, start, end)
        cell.report["ecu_cycles_in_window"] = _cycles(result.step_time_s, th, start, end)
        before = [v for t, v in log.voltage if t < start - _EPS]
        cell.report["held_voltage_v"] = before[-1] if before else None
        if kind == "ecu_crash":
            back = log.first_state(EcuState.RUN, end)
            cell.recovery_deadline_s = th.level_cycle_s + th.period_s
            cell.recovery_s = None if back is None else back - end
    return cell


def _report(result: RunResult) -> dict[str, Any]:
    """What the bench reports about a cell's run: the nodes' counters and the faults'."""
    faults = result.faults or {}
    return {
        "pump_off_at_s": [
            t - result.step_time_s for t in result.plant.get("voltage_timeout_at_s", [])
        ],
        "ecu_rejected": dict(result.ecu.get("rejected", {})),
        "ecu_faults": dict(result.ecu.get("faults", {})),
        "plant_rejected": dict(result.plant.get("rejected", {})),
        "send_errors": faults.get("send_errors", 0),
        "faults": faults.get("faults", []),
    }


#: The cells of the real-time matrix: the faults a gateway can apply (``hilbench.faults.
#: GatewayFaults``), on the ECU's sensor frames and on its own output.
REALTIME_KEYS = ("drop-level", "crc-level", "counter-level", "freeze-level", "crc-voltage")
#: Per kind of cell: the state the ECU must report in the fault's window and, where it
#: recovers, the state it must report after the window (the virtual matrix's reactions).
REACTION: dict[str, EcuState] = {
    "level_loss": EcuState.FAILSAFE,
    "model": EcuState.FAILSAFE,
    "setpoint_loss": EcuState.DEGRADED,
    "voltage_crc": EcuState.RUN,
}
RECOVERY: dict[str, EcuState] = {"level_loss": EcuState.RUN, "setpoint_loss": EcuState.RUN}


def realtime_cases() -> tuple[Case, ...]:
    """The cases of ``REALTIME_KEYS``, as ``CASES`` defines them."""
    return tuple(c for c in CASES if c.key in REALTIME_KEYS)


@dataclass
class RealtimeCell:
    """One controller under one case in real time: which states the ECU reported, not when
    (the host's scheduling is not the model's). Times in s after the step, on the log's
    wall clock; the fault's window is the gateway's, so its edges are a frame or so off."""

    controller: str
    case: Case
    reached: bool  #: ``REACTION[kind]`` reported at or after the fault's start
    recovered: bool | None  #: ``RECOVERY[kind]`` reported after its end (None: not expected)
    states_after_start: set[int]
    peak_m: float  #: the highest level on the bus (the plant's own is in its process)
    report: dict[str, Any]
    frames_in_window: dict[str, int]  #: per message, frames the recorder logged in it
    failed_e2e_in_log: dict[str, int]  #: per message, logged frames failing the E2E check
    result: RunResult = field(repr=False)


def run_cell_realtime(
    controller: PaperCase,
    case: Case,
    directory: Path,
    *,
    bus: str,
    ecu_bus: str,
    settings: Iterable[tuple[str, Any]] = (),
) -> RealtimeCell:
    """Run one cell with ``hilbench run --realtime``: the plant's and the ECU's processes
    on ``bus`` and ``ecu_bus`` (shared buses), joined by the gateway, which applies the
    case's faults. ``settings``: more (path, value) on top of the cell's (e.g. a slow
    machine's looser level timeout)."""
    from .realtime import run_realtime  # real time is needed here only

    if bus.startswith("virtual"):  # threads: the log's clock is not the step's (plant axis)
        raise ValueError("run_cell_realtime: give shared buses (remote:..., socketcan:...)")
    scenario = scenario_for(controller, case).with_settings(list(settings))
    directory.mkdir(parents=True, exist_ok=True)
    result = run_realtime(scenario, directory / f"{case.key}.log", bus=bus, ecu_bus=ecu_bus)
    log = _Log(result)
    start = case.start_s
    end = case.duration_s if case.end_s is None else case.end_s
    state = REACTION.get(case.kind)
    hit = None if state is None else log.first_state(state, start)
    if hit is not None and state == EcuState.FAILSAFE and log.volts_after(hit) != 0.0:
        hit = None  # FAILSAFE is reported with 0 V commanded
    back = RECOVERY.get(case.kind)
    return RealtimeCell(
        controller.name,
        case,
        reached=hit is not None,
        recovered=None if back is None else log.first_state(back, end) is not None,
        states_after_start=log.states(start, math.inf),
        peak_m=float(result.level_m.max()) if result.level_m.size else math.nan,
        report=_report(result),
        frames_in_window={name: log.count(name, start, end) for name in log.times},
        failed_e2e_in_log=dict(log.failed_e2e),
        result=result,
    )


def _latched_failsafe(cell: Cell, log: _Log, trigger_s: float | None) -> None:
    """A latched monitor's cell: unreachable if its trigger never came, else the time from
    the trigger to FAILSAFE at 0 V, and whether FAILSAFE then held to the end."""
    if trigger_s is None:
        cell.reachable = False
        return
    hit = log.first_state(EcuState.FAILSAFE, trigger_s, zero_volts=True)
    cell.reaction_s = None if hit is None else hit - trigger_s
    cell.report["latched_to_end"] = hit is not None and log.states(hit, math.inf) == {
        EcuState.FAILSAFE
    }


def _cycles(step_s: float, th: Thresholds, start: float, end: float) -> int:
    """The ECU's control cycles in ``[step + start, step + end)``: its schedule is
    phase + k x period from t = 0 (absolute times, to the ns)."""
    period = round(th.period_s * 1e9)
    phase = round(BASE["ecu.phase_s"] * 1e9)
    t0, t1 = round((step_s + start) * 1e9), round((step_s + end) * 1e9)
    first = -(-(t0 - phase) // period)
    last = -(-(t1 - phase) // period)
    return int(last - first)


def run_matrix(
    controllers: Iterable[PaperCase] = CONTROLLERS, cases: Iterable[Case] = CASES
) -> list[Cell]:
    """Every controller under every case (logs in a temporary directory)."""
    cells = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in cases:
            for controller in controllers:
                cells.append(run_cell(controller, case, Path(tmp)))
    return cells


def matrix_dict(cells: list[Cell]) -> dict[str, Any]:
    """The matrix as ``hilbench fault-matrix --json`` writes it (``hilbench report
    --fault-matrix`` reads it): the shared settings (``BASE``), the controllers and the
    faults in the table's order, and one entry per cell (``Cell.to_dict``)."""
    controllers = list(dict.fromkeys(c.controller for c in cells))
    keys = {c.case.key for c in cells}
    return {
        "settings": {
            "base": {k: list(v) if isinstance(v, tuple) else v for k, v in BASE.items()},
            "model_tolerance_m": MODEL_TOLERANCE_M,
            "tank_height_m": TANK_HEIGHT_M,
        },
        "fault_matrix": {
            "controllers": controllers,
            "faults": [
                {
                    "fault": case.key,
                    "kind": case.kind,
                    "expected": case.expected,
                    "faults": list(case.faults),
                    "setpoint_m": case.setpoint_m,
                    "duration_s": case.duration_s,
                }
                for case in CASES
                if case.key in keys
            ],
            "cells": [c.to_dict() for c in cells],
        },
    }


def write_matrix_json(cells: list[Cell], path: Path, option: str = "--json") -> None:
    """``matrix_dict(cells)`` written whole at ``path`` (``hilbench.outputs``: its folder's
    lock taken, through no symbolic link, by a rename)."""
    from .outputs import claim, write_atomic

    claim(path.parent, {option: path}, option=option)
    write_atomic(path, json.dumps(matrix_dict(cells), indent=2) + "\n")


def _ms(values: list[float]) -> str:
    if not values:
        return "—"
    lo, hi = min(values) * 1e3, max(values) * 1e3
    return f"{lo:.0f} ms" if round(lo) == round(hi) else f"{lo:.0f}–{hi:.0f} ms"


def markdown_table(cells: list[Cell]) -> str:
    """The README's table: per case, the expected reaction, its deadline, the measured
    reaction and recovery (min–max over the controllers), the peak level and the report."""
    rows = [
        (
            "| fault (after the step) | expected reaction | deadline | measured reaction | "
            "recovery (deadline) | peak level, max | bench reports |"
        ),
        "| --- | --- | ---: | ---: | --- | ---: | --- |",
    ]
    for case in CASES:
        group = [c for c in cells if c.case == case]
        if not group:
            continue
        reached = [c.reaction_s for c in group if c.reaction_s is not None]
        unreachable = [c.controller for c in group if not c.reachable]
        deadline = group[0].deadline_s
        measured = _ms(reached)
        if unreachable:
            measured += f" (not reachable: {', '.join(unreachable)})"
        rec = [c.recovery_s for c in group if c.recovery_s is not None]
        rdl = group[0].recovery_deadline_s
        recovery = "—" if rdl is None else f"{_ms(rec)} ({rdl * 1e3:.0f} ms)"
        peak = max(c.peak_m for c in group)
        over = [c.controller for c in group if c.overflow]
        peak_s = f"{peak:.3f} m" + (f" **overflow: {', '.join(over)}**" if over else "")
        spec = ", ".join(f"`{f}`" for f in case.faults) or f"step to {case.setpoint_m:g} m"
        rows.append(
            f"| {spec} | {case.expected} | "
            f"{'—' if deadline is None else f'{deadline * 1e3:.0f} ms'} | {measured} | "
            f"{recovery} | {peak_s} | {_reports(group)} |"
        )
    return "\n".join(rows)


def _reports(group: list[Cell]) -> str:
    """The counters that say what happened, min–max over the controllers."""
    keys: dict[str, list[int]] = {}
    for c in group:
        r = c.report
        flat = {f"ECU {k}": v for k, v in r["ecu_rejected"].items()}
        flat.update({f"plant {k}": v for k, v in r["plant_rejected"].items()})
        if r["send_errors"]:
            flat["send_errors"] = r["send_errors"]
        for f in r["faults"]:
            for k in ("dropped", "corrupted", "frozen_samples"):
                if f[k]:
                    flat[k] = f[k]
            if f["down_at_s"]:
                flat["down/up (step+ms)"] = -1
        for k, v in flat.items():
            keys.setdefault(k, []).append(v)
    parts = []
    for k, vs in keys.items():
        if k.startswith("down/up"):
            cell = group[0]
            f = cell.report["faults"][0]
            assert cell.result is not None
            t0 = cell.result.step_time_s
            parts.append(
                "down/up at step+"
                + "/".join(f"{(x - t0) * 1e3:.0f}" for x in f["down_at_s"] + f["up_at_s"])
                + " ms"
            )
        else:
            parts.append(f"{k}: {min(vs)}" + (f"–{max(vs)}" if min(vs) != max(vs) else ""))
    return "; ".join(parts) or "—"
