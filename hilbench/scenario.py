"""One bench run in virtual time: tester, plant and ECU on a python-can bus, recorded.

``Scenario`` says what to run; ``run_scenario`` builds the three nodes, steps them in virtual
time, records every frame to a candump log through ``can.Logger``, and returns a
``RunResult`` with the step metrics of the plant's true level (what the paper plots) and of
the level as it was seen on the bus.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np
import pump_dbc
from cantools.database.can import Database

from firmware_sim import (
    DerivativeOn,
    EcuConfig,
    MonitorConfig,
    PumpEcu,
    QFormat,
    TankModel,
    voltage_limits,
)
from nodekit import BusSpec, open_bus
from plant_sim import (
    LevelSensorConfig,
    PlantNode,
    PumpTankParams,
    supply_range,
    tank_height,
    voltage_timeout,
)

from .dbc import derive_dbc, load_dbc, normalise_resolutions
from .errors import BusOpenError, ConfigError
from .faults import Fault, FaultPlan, parse_fault
from .interrupt import deferred
from .metrics import PAPER_CRITERIA, StepMetrics, last_per_instant, step_metrics
from .recorder import Recorder
from .runtime import Node, RuntimeStats, VirtualRuntime
from .tester import Tester
from .wire import Wire, WireConfig

__all__ = [
    "INTERFACES",
    "MIN_PERIOD_S",
    "BenchNodes",
    "RunResult",
    "Scenario",
    "build_nodes",
    "collect_result",
    "ecu_fail_safe",
    "open_bus_factory",
    "run_scenario",
    "scenario_database",
    "sensor_timeout_s",
    "slug",
]

#: The shortest period a node may run at: one 8-byte CAN frame alone takes about 111 us at
#: 1 Mbit/s, so anything faster is a typo, and it would make a run of seconds last hours.
MIN_PERIOD_S = 1e-5

#: python-can interfaces the virtual-time runtime can use. ``hilbench`` is our lean bus
#: (``hilbench.vbus``); ``virtual`` is python-can's own, kept selectable to compare.
INTERFACES = ("hilbench", "virtual")


def slug(name: str) -> str:
    """A file name from a run name: ``"PID 12/15/3"`` -> ``"pid-12-15-3"``."""
    return re.sub(r"[^a-z0-9.]+", "-", name.lower()).strip("-")


@dataclass(frozen=True)
class Scenario:
    """A step test of the loop. Times in seconds; ``None`` periods mean the DBC cycle time."""

    name: str
    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    open_loop: bool = False
    ecu_period_s: float | None = 0.001
    ecu_phase_s: float = 0.0  #: when in its period the control task runs (sensors at 0)
    level_period_s: float | None = None
    speed_period_s: float | None = None
    probe_period_s: float = 0.001  #: how often the plant's true level is recorded
    step_at_s: float = 0.5
    setpoint_m: float = 1.0  #: the setpoint after the step
    setpoint_before_m: float = 0.0  #: the setpoint until the step
    duration_s: float = 10.0  #: simulated time after the step
    derivative_on: str = "error"
    derivative_filter_s: float = 0.0
    interface: str = "hilbench"
    channel: str = "vcan0"
    dbc: str | None = None  #: DBC path; None: the bench's pump.dbc
    plant: PumpTankParams = field(default_factory=PumpTankParams)
    wire: WireConfig | None = None  #: None: frames arrive the instant they are sent
    #: The motor's supply (min, max) V: the plant clips the applied armature voltage to it
    #: (min 0: the pump cannot run backwards). None: any commanded voltage is applied.
    supply_v: tuple[float, float] | None = None
    #: The tank's top, m: the plant's level never exceeds it, the excess spills and is
    #: counted (``spilled_m3``, ``overflow_s``). None: no top (the paper's tank).
    tank_height_m: float | None = None
    #: The level never below 0 (an empty tank; only a pump running backwards drives it
    #: there). False: the paper's linear model (the level may go negative).
    level_floor: bool = False
    #: The pump driver's watchdog, s: no accepted voltage frame for this long and the
    #: driver applies 0 V (``PlantNode(voltage_timeout_s=...)``). None: the last voltage is
    #: held for as long as no frame comes (the paper's plant).
    pump_timeout_s: float | None = None
    #: The ECU PID's output limits (min, max) V, where its anti-windup acts. None: the DBC
    #: range of MotorVoltage.Voltage.
    ecu_limits_v: tuple[float, float] | None = None
    #: ``"Qm.n"`` (e.g. ``"Q16.16"``): the ECU's PID in that fixed-point format. None: float.
    fixed_point: str | None = None
    #: Signal -> new scale: the run uses a DBC derived from ``dbc`` (``hilbench.dbc.derive_dbc``).
    #: A dict is accepted and kept as pairs (the dataclass stays hashable).
    resolutions: tuple[tuple[str, float], ...] = ()
    level_adc_bits: int | None = None  #: the level sensor's ADC (None: none)
    level_full_scale_m: float = 2.0  #: the ADC's full scale, m
    level_noise_m: float = 0.0  #: Gaussian noise before the ADC (standard deviation), m
    noise_seed: int = 0  #: seed of the level sensor's noise
    #: Faults on the time line (``hilbench.faults``); spec strings (``"drop:TankLevel@1-1.5"``)
    #: are accepted and parsed. Virtual time only.
    faults: tuple[Fault, ...] = ()
    #: The ECU's fail-safe monitors (``firmware_sim.monitors``): on by default; their thresholds
    #: never trip in a normal run (the paper preset peaks at 1.49 m).
    ecu_monitors: bool = True
    #: At or above it the ECU stops the pump, latched. None: off (the paper's tank has no top).
    ecu_high_high_m: float | None = None
    #: The ECU's plausible levels are [-0.05, this] m, its setpoints [0, this]. None: any.
    ecu_tank_height_m: float | None = None
    #: No good level frame for this long: FAILSAFE. None: 5 of the level's periods (the DBC
    #: cycle time, or ``level_period_s`` if slower).
    ecu_level_timeout_s: float | None = None
    #: The ECU's model check: the level against the tank model (eq. 11) driven by the
    #: measured pump speed, calibrated with this scenario's ``plant`` (A, Rf, Kf); a residual
    #: above this many metres for 0.1 s latches FAILSAFE. None: off.
    ecu_model_tolerance_m: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "faults", _faults(self.faults))
        object.__setattr__(self, "resolutions", normalise_resolutions(self.resolutions))
        bits = self.level_adc_bits
        if bits is not None and not (isinstance(bits, int) and not isinstance(bits, bool)
                                     and 1 <= bits <= 32):
            raise ConfigError(f"level_adc_bits must be a whole number from 1 to 32, got {bits!r}")
        if not (_real(self.level_full_scale_m) and self.level_full_scale_m > 0):
            raise ConfigError(f"level_full_scale_m must be a finite number of metres > 0, got "
                              f"{self.level_full_scale_m!r}")
        if not (_real(self.level_noise_m) and self.level_noise_m >= 0):
            raise ConfigError(f"level_noise_m must be a finite number of metres >= 0, got "
                              f"{self.level_noise_m!r}")
        seed = self.noise_seed
        if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
            raise ConfigError(f"noise_seed must be a whole number >= 0, got {seed!r}")
        for key in ("ecu_period_s", "level_period_s", "speed_period_s", "probe_period_s"):
            value = getattr(self, key)
            if value is not None and not (math.isfinite(value) and value >= MIN_PERIOD_S):
                raise ConfigError(f"{key} must be at least {MIN_PERIOD_S:g} s, got {value!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s must be a positive number of seconds, got {self.duration_s!r}")
        if not (math.isfinite(self.step_at_s) and self.step_at_s >= 0):
            raise ConfigError(f"step_at_s must be >= 0 s, got {self.step_at_s!r}")
        if self.interface not in INTERFACES:
            raise ConfigError(f"interface {self.interface!r} is not one of {', '.join(INTERFACES)}")
        for key, check in (("supply_v", supply_range), ("ecu_limits_v", voltage_limits)):
            value = getattr(self, key)
            if value is not None:
                try:
                    object.__setattr__(self, key, check(value))  # a tuple of floats
                except ValueError as err:
                    raise ConfigError(f"{key} {err}") from None
        if self.tank_height_m is not None:
            try:
                object.__setattr__(self, "tank_height_m", tank_height(self.tank_height_m))
            except ValueError as err:
                raise ConfigError(f"tank_height_m {err}") from None
        if self.pump_timeout_s is not None:
            try:
                object.__setattr__(self, "pump_timeout_s", voltage_timeout(self.pump_timeout_s))
            except ValueError as err:
                raise ConfigError(f"pump_timeout_s {err}") from None
        tol = self.ecu_model_tolerance_m
        if tol is not None and not (_real(tol) and tol > 0):
            raise ConfigError(f"ecu_model_tolerance_m must be a finite number of metres > 0, "
                              f"got {tol!r}")
        if not isinstance(self.level_floor, bool):
            raise ConfigError(f"level_floor must be true or false, got {self.level_floor!r}")
        if self.fixed_point is not None:
            try:
                object.__setattr__(self, "fixed_point", str(QFormat.parse(self.fixed_point)))
            except ValueError as err:
                raise ConfigError(f"fixed_point: {err}") from None
        try:
            DerivativeOn(self.derivative_on)
        except ValueError:
            raise ConfigError(
                f"derivative_on must be 'error' or 'measurement', got {self.derivative_on!r}"
            ) from None

    @property
    def level_sensor(self) -> LevelSensorConfig:
        """The plant's level sensor as the scenario sets it (ideal unless told otherwise)."""
        return LevelSensorConfig(adc_bits=self.level_adc_bits, full_scale_m=self.level_full_scale_m,
                                 noise_m=self.level_noise_m, seed=self.noise_seed)


def _faults(value: Any) -> tuple[Fault, ...]:
    """``faults`` as a tuple of ``Fault`` (spec strings parsed), or a ConfigError naming it."""
    if isinstance(value, (str, Fault)) or not isinstance(value, (tuple, list)):
        raise ConfigError(f"faults must be a list of faults, got {value!r}")
    out = []
    for i, item in enumerate(value):
        try:
            out.append(item if isinstance(item, Fault) else parse_fault(item)
                       if isinstance(item, str) else None)
        except ValueError as err:
            raise ConfigError(f"faults[{i}]: {err}") from None
        if out[-1] is None:
            raise ConfigError(f"faults[{i}]: expected a fault spec string, got {item!r}")
    return tuple(out)  # type: ignore[arg-type]


def _real(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def scenario_database(scenario: Scenario) -> Database:
    """The DBC the run uses: ``scenario.dbc`` (default ``pump.dbc``), or the variant derived
    from it with ``scenario.resolutions``. Every node and the recorder get this one."""
    if scenario.resolutions:
        return derive_dbc(scenario.resolutions, scenario.dbc)
    return load_dbc(scenario.dbc)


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
    t: np.ndarray = field(repr=False)
    level_m: np.ndarray = field(repr=False)
    bus_t: np.ndarray = field(repr=False)
    bus_level_m: np.ndarray = field(repr=False)
    timing: dict[str, Any] = field(default_factory=dict)  #: real time: jitter, latency, ...
    wire: dict[str, Any] | None = None  #: with a wire model: load, lost frames, waits
    #: with faults: per fault what it did (``hilbench.faults.FaultPlan.report``), and the
    #: runtime's send errors
    faults: dict[str, Any] | None = None


class _Truth:
    """The plant probe: keeps the true level's batches, joined once at the end.

    With ``spill`` (a file path), each batch goes to that file instead, as float64, and is
    read back (and the file removed) at the end: a real-time run of any length then holds
    no samples in memory."""

    def __init__(self, period_s: float, spill: Path | None = None) -> None:
        self.period_ns = round(period_s * 1e9)
        self._h: list[np.ndarray] = []
        self._spill = spill
        self._file = open(spill, "wb") if spill is not None else None  # noqa: SIM115

    def __call__(self, first_s: float, rows: np.ndarray) -> None:
        h = np.ascontiguousarray(rows[:, 2])
        if self._file is not None:
            self._file.write(h.tobytes())
        else:
            self._h.append(h)

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(t, h): the probe's batches have no gaps, so the n-th sample is at n periods."""
        if self._file is not None and self._spill is not None:
            self._file.close()
            h = np.fromfile(self._spill, dtype=np.float64)
            self._spill.unlink()
            self._file, self._h = None, [h]
        h = np.concatenate(self._h) if self._h else np.empty(0)
        return np.arange(h.size) * self.period_ns * 1e-9, h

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
    if scenario.interface == "virtual":
        # python-can's virtual bus stamps frames with time.time() unless told not to.
        options.update(preserve_timestamps=True, receive_own_messages=False)
    spec = BusSpec(scenario.interface, scenario.channel, options)
    return lambda: open_bench_bus(spec)


@dataclass
class BenchNodes:
    """The three nodes of a scenario, built from it, and the probe on the plant's truth."""

    db: Any
    truth: _Truth
    tester: Tester
    plant: PlantNode
    ecu: PumpEcu
    #: builds the ECU afresh, as ``ecu`` was built: how a crashed ECU restarts
    make_ecu: Any = None

    def in_order(self) -> list[Node]:
        """Sensors before the controller that reads them: see hilbench.runtime."""
        return [self.tester, self.plant, self.ecu]


def build_nodes(scenario: Scenario, *, truth_spill: Path | None = None) -> BenchNodes:
    """Load the DBC and build tester, plant and ECU as ``scenario`` says. ``truth_spill``:
    a file for the plant's true level while the run lasts (see ``_Truth``)."""
    db = scenario_database(scenario)
    tester = Tester(
        db,
        step_at_s=scenario.step_at_s,
        setpoint_before_m=scenario.setpoint_before_m,
        setpoint_after_m=scenario.setpoint_m,
        mode="OPEN_LOOP" if scenario.open_loop else "AUTO",
    )
    truth = _Truth(scenario.probe_period_s, truth_spill)
    try:
        plant = PlantNode(
            db,
            params=scenario.plant,
            level_period_s=scenario.level_period_s,
            speed_period_s=scenario.speed_period_s,
            probe_period_s=scenario.probe_period_s,
            probe=truth,
            supply_v=scenario.supply_v,
            level_sensor=scenario.level_sensor,
            tank_height_m=scenario.tank_height_m,
            level_floor=scenario.level_floor,
            voltage_timeout_s=scenario.pump_timeout_s,
        )
        ecu_config = EcuConfig(
            kp=scenario.kp,
            ki=scenario.ki,
            kd=scenario.kd,
            period_s=scenario.ecu_period_s,
            phase_s=scenario.ecu_phase_s,
            derivative_on=DerivativeOn(scenario.derivative_on),
            derivative_filter_s=scenario.derivative_filter_s,
            voltage_min_v=None if scenario.ecu_limits_v is None else scenario.ecu_limits_v[0],
            voltage_max_v=None if scenario.ecu_limits_v is None else scenario.ecu_limits_v[1],
            fixed_point=scenario.fixed_point,
            monitors=ecu_fail_safe(scenario, db),
        )
        ecu = PumpEcu(db, ecu_config)
    except ValueError as err:
        truth.series()  # closes and removes a spill file
        raise ConfigError(str(err)) from err
    return BenchNodes(db, truth, tester, plant, ecu, make_ecu=lambda: PumpEcu(db, ecu_config))


def ecu_fail_safe(scenario: Scenario, db: Any) -> MonitorConfig:
    """The ECU's fail-safe settings ``scenario`` asks for: the one place both the harness's
    ECU (``build_nodes``) and an ECU process's command line (``node_commands``) take them
    from."""
    model = None
    if scenario.ecu_model_tolerance_m is not None:
        p = scenario.plant
        model = TankModel(area_m2=p.A, outlet_s_per_m2=p.Rf, kf_rad_per_m3=p.Kf)
    return MonitorConfig(
        enabled=scenario.ecu_monitors,
        high_high_m=scenario.ecu_high_high_m,
        tank_height_m=scenario.ecu_tank_height_m,
        level_timeout_s=sensor_timeout_s(scenario.ecu_level_timeout_s,
                                         scenario.level_period_s, db, "TankLevel"),
        speed_timeout_s=sensor_timeout_s(None, scenario.speed_period_s, db, "PumpSpeed"),
        tank_model=model,
        model_tolerance_m=(MonitorConfig.model_tolerance_m if scenario.ecu_model_tolerance_m
                           is None else scenario.ecu_model_tolerance_m),
    )


def sensor_timeout_s(given: float | None, period_s: float | None, db: Any,
                     message: str) -> float | None:
    """An ECU deadline on a sensor frame: as ``given``, or None (the ECU's default, from the
    DBC cycle time) unless the plant sends ``message`` every ``period_s``, more slowly than
    the DBC says: then as many of the plant's periods (the ECU must not time out on a
    sensor the scenario made slow)."""
    if given is not None or period_s is None:
        return given
    cycle = pump_dbc.cycle_time_s(db.get_message_by_name(message))
    if cycle is not None and period_s <= cycle:
        return None
    return MonitorConfig.timeout_cycles * period_s


def run_scenario(scenario: Scenario, log_path: str | Path) -> RunResult:
    """Run ``scenario`` in virtual time, writing its candump log to ``log_path``."""
    nodes = build_nodes(scenario)
    tester = nodes.tester
    end_s = scenario.step_at_s + scenario.duration_s
    recorder = Recorder(log_path, nodes.db.get_message_by_name("TankLevel"))
    wire = Wire(scenario.wire) if scenario.wire is not None else None
    plan = None
    runtime: VirtualRuntime | None = None
    try:
        if scenario.faults:
            try:
                plan = FaultPlan(scenario.faults, nodes.db, step_time=lambda: tester.step_time_s,
                                 factories={"ecu": nodes.make_ecu})
                plan.check(nodes.in_order())
            except ValueError as err:
                raise ConfigError(f"faults: {err}") from None
        with VirtualRuntime(nodes.in_order(), open_bus_factory(scenario), [recorder],
                            wire=wire, faults=plan) as runtime, deferred():
            stats = runtime.run(end_s)
            # The step may have waited for the ECU; keep the promised time after it.
            if tester.step_time_s is not None and tester.step_time_s > scenario.step_at_s:
                stats = runtime.run(tester.step_time_s + scenario.duration_s)
            if plan is not None:  # a restarted ECU is a new node: report the one running now
                nodes.ecu = plan.node_of(runtime.nodes[2])
    except KeyboardInterrupt as err:
        # Ctrl-C or SIGTERM: say what the log holds (it is complete: see hilbench.interrupt).
        recorder.stop()
        frames = sum(recorder.counts().values())
        now = runtime.now if runtime is not None else 0.0
        err.args = (f"{recorder.path} holds the {frames} frames sent before t = {now:.6f} s",)
        raise
    finally:
        recorder.stop()
    if tester.step_time_s is None:
        why = ""
        if wire is not None and wire.stats.offered_load(stats.end_s) > 1:
            why = (f": the bus is overloaded (the frames offered need "
                   f"{100 * wire.stats.offered_load(stats.end_s):.0f} % of it), so the ECU's "
                   "status frames, the lowest priority, never got through")
        raise ConfigError(f"{scenario.name}: the ECU never reached RUN, so no step was applied{why}")
    result = collect_result(scenario, nodes, recorder, t_step=tester.step_time_s, runtime=stats)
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
    t, h = nodes.truth.series()
    if t.size == 0:
        t, h = bus_t, bus_h
        timing = {**(timing or {}), "bench_from": "bus"}
    bench = step_metrics(t, h, t_step=t_step)
    bus = step_metrics(bus_t, bus_h, t_step=t_step)
    names = {m.frame_id: m.name for m in nodes.db.messages}
    keep = t >= t_step
    bus_keep = bus_t >= t_step
    return RunResult(
        scenario=scenario,
        step_time_s=t_step,
        bench=bench,
        bus=bus,
        meets_criteria=PAPER_CRITERIA.met(bench, scenario.setpoint_m),
        frames={names.get(i, f"0x{i:X}"): n for i, n in sorted(recorder.counts().items())},
        ecu=_counters(nodes.ecu.counters),
        plant=_counters(nodes.plant.counters),
        runtime=runtime,
        log=recorder.path,
        t=t[keep] - t_step,
        level_m=h[keep],
        bus_t=bus_t[bus_keep] - t_step,
        bus_level_m=bus_h[bus_keep],
        timing=timing or {},
    )


def _counters(counters: Any) -> dict[str, Any]:
    return asdict(counters)
