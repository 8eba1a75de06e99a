"""The pump ECU application: receives level, speed and setpoint; runs the PID; drives the pump.

Like every node it is a step function (see ``plant_sim.node``): no clock, no bus. The control
task runs at ``period_s`` on an integer-nanosecond schedule starting at t = 0; the latest
accepted level frame is the measurement. Before any level frame has been accepted the ECU
stays in INIT and commands 0 V. Status frames go out at their DBC cycle time (or every
control cycle if that is slower).

The fail-safe (deadlines, plausibility, stuck level, high-high, the model check) and the
state machine it drives are ``firmware_sim.monitors``: see its docstring for the table of
monitors and states. ``EcuConfig.monitors`` holds their settings (``MonitorConfig``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import can
import pump_dbc
from cantools.database.can import Database
from pump_dbc import ACCEPTED, E2EStatus

from nodekit.ranges import volt_range

from .fixed_pid import FixedPid, QFormat
from .monitors import EcuState, MonitorConfig, Monitors
from .pid import DerivativeOn, Pid, PidTerms

__all__ = [
    "EcuConfig",
    "EcuCounters",
    "Mode",
    "PumpEcu",
    "voltage_limits",
]


def voltage_limits(value: tuple[float, float]) -> tuple[float, float]:
    """Output limits ``(min, max)`` in V as floats, or a ``ValueError`` saying what is wrong
    (the caller names the setting): finite and ``min < max``. Whether they lie within the
    DBC's range is the ECU's check, once it has the DBC."""
    return volt_range(value)


class Mode(IntEnum):
    """``LevelSetpoint.Mode``, what the tester asks for."""

    STOP = 0  #: 0 V, PID reset
    AUTO = 1  #: closed loop: the PID on the level error
    OPEN_LOOP = 2  #: the paper's uncontrolled system: voltage = setpoint x 1 V/m
    RESET = 3  #: clear the latched faults, then STOP (never the ECU's mode itself)


@dataclass(frozen=True)
class EcuConfig:
    """The ECU's calibration. Voltage limits default to the DBC range of ``Voltage``."""

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    period_s: float | None = None  #: control period; default: MotorVoltage's cycle time
    #: When the control task runs within its period, s: at ``phase_s + k * period``. A
    #: phase after the sensors' sampling instant models a task that runs once the sample
    #: has arrived (in real time the sample cannot be used at the very instant it is taken).
    phase_s: float = 0.0
    derivative_on: DerivativeOn = DerivativeOn.ERROR
    derivative_filter_s: float = 0.0
    #: The PID's output limits (its anti-windup acts at them), V; each defaults to the end of
    #: MotorVoltage.Voltage's DBC range and must lie within it.
    voltage_min_v: float | None = None
    voltage_max_v: float | None = None
    #: ``"Qm.n"`` (e.g. ``"Q16.16"``): run the PID in that fixed-point format
    #: (``firmware_sim.fixed_pid``); None: in double-precision floating point.
    fixed_point: str | None = None
    #: The fail-safe monitors' settings (``firmware_sim.monitors``).
    monitors: MonitorConfig = field(default_factory=MonitorConfig)


@dataclass
class EcuCounters:
    """What the ECU saw; faults on the bus are counted, never raised."""

    control_cycles: int = 0
    accepted: dict[str, int] = field(default_factory=dict)  # message name -> frames used
    rejected: dict[str, int] = field(default_factory=dict)  # "Msg:reason" -> frames
    ignored_frames: int = 0  # ids the ECU does not receive
    output_limited_cycles: int = 0
    overruns: int = 0  # control cycles skipped because the task ran a period or more late
    diagnostics_clipped: int = 0  # status values saturated at their DBC range
    #: Times each monitor tripped (Fault name -> count), and FAILSAFE entries.
    faults: dict[str, int] = field(default_factory=dict)
    failsafe_entries: int = 0
    resets: int = 0  # RESET frames accepted
    #: With a tank model: the largest |level - model| compared while no fault was set, m
    model_residual_max_m: float = 0.0
    #: fixed point only: values clamped to the format's range, by where (see FixedPid)
    fixed_point_saturated: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class _Outputs:
    """The control task's schedule and output limits, resolved against the DBC."""

    period_ns: int
    status_period_ns: int
    voltage_min_v: float
    voltage_max_v: float


def _resolve_outputs(config: EcuConfig, voltage: pump_dbc.FrameCodec,
                     status: pump_dbc.FrameCodec) -> _Outputs:
    """The period (default: MotorVoltage's DBC cycle time), the status frames' period (their
    DBC cycle time, at least the period) and the voltage limits (default: the DBC range of
    MotorVoltage.Voltage, and within it); a ``ValueError`` saying what is wrong."""
    period_s = config.period_s
    if period_s is None:
        period_s = pump_dbc.cycle_time_s(voltage.message)
    if period_s is None or not (math.isfinite(period_s) and period_s > 0):
        raise ValueError(f"ECU period must be a positive number of seconds, got {period_s!r}")
    period_ns = round(period_s * 1e9)
    if period_ns <= 0:
        raise ValueError(f"ECU period must be at least 1 ns, got {period_s!r} s")
    status_s = pump_dbc.cycle_time_s(status.message) or period_s
    vmin, vmax = voltage.limits["Voltage"]
    low = vmin if config.voltage_min_v is None else config.voltage_min_v
    high = vmax if config.voltage_max_v is None else config.voltage_max_v
    if not (vmin <= low < high <= vmax):
        raise ValueError(
            f"ECU voltage limits [{low:g}, {high:g}] V must "
            f"satisfy min < max within MotorVoltage.Voltage's DBC range [{vmin:g}, {vmax:g}]"
        )
    return _Outputs(period_ns, max(round(status_s * 1e9), period_ns), low, high)


def _make_pid(config: EcuConfig, out: _Outputs) -> Pid | FixedPid:
    """The PID the configuration asks for (floating or fixed point), limited to ``out``."""
    if config.fixed_point is None:
        return Pid(
            config.kp,
            config.ki,
            config.kd,
            derivative_on=config.derivative_on,
            derivative_filter_s=config.derivative_filter_s,
            output_min=out.voltage_min_v,
            output_max=out.voltage_max_v,
        )
    return FixedPid(
        config.kp,
        config.ki,
        config.kd,
        fmt=QFormat.parse(config.fixed_point),
        dt_s=out.period_ns * 1e-9,
        derivative_on=config.derivative_on,
        derivative_filter_s=config.derivative_filter_s,
        output_min=out.voltage_min_v,
        output_max=out.voltage_max_v,
    )


class PumpEcu:
    """The pump ECU node."""

    name = "ecu"

    def __init__(self, db: Database, config: EcuConfig) -> None:
        self.config = config
        c = {m.name: pump_dbc.FrameCodec(db, m.name) for m in db.messages}
        self._voltage = c["MotorVoltage"]
        self._status = c["EcuStatus"]
        self._terms1 = c["EcuPidTerms1"]
        self._terms2 = c["EcuPidTerms2"]
        out = _resolve_outputs(config, self._voltage, self._status)
        self.period_ns = out.period_ns
        self.period_s = self.period_ns * 1e-9
        self._rx_count_max = int(self._status.limits["RxErrorCount"][1])  # saturates there
        self.status_period_ns = out.status_period_ns
        self.voltage_min_v = out.voltage_min_v
        self.voltage_max_v = out.voltage_max_v
        self.pid = _make_pid(config, out)
        # Only what the DBC says the ECU receives, by id: (receiver, handler, message,
        # signal, attribute). A measurement's value goes to the attribute; a command has a
        # handler that may refuse it.
        self._rx = {
            c[name].frame_id: (pump_dbc.E2EReceiver(c[name]), handler, name, signal, attribute)
            for name, handler, signal, attribute in (
                ("TankLevel", self._on_level, "Level", "level_m"),
                ("PumpSpeed", self._on_speed if config.monitors.enabled
                 and config.monitors.tank_model else None, "Speed", "speed_rad_s"),
                ("LevelSetpoint", self._on_setpoint, "", ""),
            )
        }
        for _, _, name, _, _ in self._rx.values():
            if not any("ECU" in s.receivers for s in c[name].message.signals):
                raise ValueError(f"the DBC does not say the ECU receives {name}: no signal of "
                                 "it lists ECU as a receiver")
        self._accepted = {entry[2]: 0 for entry in self._rx.values()}
        self.counters = EcuCounters(accepted=self._accepted)
        if isinstance(self.pid, FixedPid):
            self.counters.fixed_point_saturated = self.pid.saturations  # the same dict, live
        #: The fail-safe monitors, their thresholds and state (``firmware_sim.monitors``).
        self.monitors = Monitors(config.monitors, c["TankLevel"], c["LevelSetpoint"],
                                 c["PumpSpeed"], self.voltage_max_v, self.counters)
        #: With the model check, a step's frames are handled in time-stamp order, PumpSpeed
        #: first among equals: a level is compared with the model at the speed sampled
        #: with it.
        self._speed_id = c["PumpSpeed"].frame_id
        #: The standard ids the ECU receives: a runner on a real bus can filter the rest
        #: (on socketcan, in the kernel).
        self.rx_ids = frozenset(self._rx)
        self.state = EcuState.INIT
        self.mode = Mode.STOP
        self.setpoint_m = 0.0
        self.level_m: float | None = None
        self.speed_rad_s: float | None = None
        self.voltage_v = 0.0
        self.terms: PidTerms | None = None
        self._now_ns = 0  # the instant being stepped (frames are stamped with it)
        if not (math.isfinite(config.phase_s) and 0 <= config.phase_s < self.period_s):
            raise ValueError(
                f"ECU phase must be in [0, period) = [0, {self.period_s}) s, got {config.phase_s!r}"
            )
        self._control_due_ns = self._status_due_ns = round(config.phase_s * 1e9)

    # -- the node interface ---------------------------------------------------------------

    def next_deadline(self) -> float:
        return self._control_due_ns * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        self._now_ns = now_ns = round(now * 1e9)
        self._receive(inbox)
        if now_ns < self._control_due_ns:
            return []
        self._control_due_ns += self.period_ns
        if self._control_due_ns <= now_ns:
            # Run late (real time, a busy machine): skip the cycles that were missed rather
            # than catch up in a burst on one measurement, and count them.
            missed = (now_ns - self._control_due_ns) // self.period_ns + 1
            self._control_due_ns += missed * self.period_ns
            self.counters.overruns += missed
        out = [self._control(now)]
        if now_ns >= self._status_due_ns:
            out.extend(self._status_frames(now))
            self._status_due_ns += self.status_period_ns
        return out

    # -- receiving ------------------------------------------------------------------------
    # Only what the DBC says the ECU receives is looked at; a frame is used only if its
    # length, CRC and counter pass (pump_dbc.E2EReceiver). Everything else is counted.

    def _receive(self, inbox: list[can.Message]) -> None:
        rx = self._rx
        monitors = self.monitors
        model = monitors.model_on
        if model and len(inbox) > 1:
            speed_id = self._speed_id
            inbox = sorted(inbox, key=lambda m: (m.timestamp, m.arbitration_id != speed_id))
        for msg in inbox:
            entry = (None if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame
                     else rx.get(msg.arbitration_id))
            if entry is None:
                self.counters.ignored_frames += 1
                continue
            receiver, handler, name, signal, attribute = entry
            status = receiver.check(msg.data)
            if status not in ACCEPTED:
                monitors.refused(name, status)
                self._reject(name, status.value)
                continue
            if status is E2EStatus.OK_SOME_LOST:
                monitors.counter_error = True
            values = receiver.codec.decode(msg.data)
            if model:  # the model runs on the frames' time stamps: the sensors' time base
                monitors.stamp_ns = round(msg.timestamp * 1e9)
            if handler is None:  # a measurement: keep its value (the common case, inline)
                setattr(self, attribute, values[signal])
            elif not handler(values):
                continue
            self._accepted[name] += 1

    def _reject(self, name: str, reason: str) -> None:
        key = f"{name}:{reason}"
        self.counters.rejected[key] = self.counters.rejected.get(key, 0) + 1

    def _on_level(self, values: dict[str, float]) -> bool:
        level = values["Level"]
        if not self.monitors.level(level, self._now_ns):
            self._reject("TankLevel", "out_of_range")
            return False
        self.level_m = level
        return True

    def _on_speed(self, values: dict[str, float]) -> bool:
        """A speed frame, with the model check armed: the monitors' model moves on with it."""
        speed = values["Speed"]
        if not self.monitors.speed(speed, self._now_ns):
            self._reject("PumpSpeed", "out_of_range")
            return False
        self.speed_rad_s = speed
        return True

    def _on_setpoint(self, values: dict[str, float]) -> bool:
        try:
            mode = Mode(int(values["Mode"]))
        except ValueError:
            self.monitors.bad_mode()
            self._reject("LevelSetpoint", "bad_mode")
            return False
        setpoint = values["Setpoint"]
        if not self.monitors.setpoint(setpoint, mode is Mode.AUTO, self._now_ns):
            self._reject("LevelSetpoint", "setpoint_range")
            return False
        if mode is Mode.RESET:
            self.monitors.reset()
            self.counters.resets += 1
            mode = Mode.STOP
        if mode is not self.mode:
            self.pid.reset()  # a fresh start in the new mode: no integral carried over
        self.mode = mode
        self.setpoint_m = setpoint
        return True

    # -- the control task -----------------------------------------------------------------

    def _control(self, now: float) -> can.Message:
        self.counters.control_cycles += 1
        self.terms = None
        state = self.monitors.supervise(round(now * 1e9), self.level_m, self.voltage_v)
        if state is EcuState.FAILSAFE and self.state is not EcuState.FAILSAFE:
            self.pid.reset()  # no integral or derivative history carried through the fault
            self.counters.failsafe_entries += 1
        self.state = state
        if self.level_m is None or state is EcuState.FAILSAFE:
            voltage = 0.0
        else:
            if self.mode is Mode.AUTO:
                self.terms = self.pid.update(self.setpoint_m, self.level_m, self.period_s)
                voltage = self.terms.output
                self.counters.output_limited_cycles += self.terms.limited
            elif self.mode is Mode.OPEN_LOOP:
                voltage = min(max(self.setpoint_m, self.voltage_min_v), self.voltage_max_v)
            else:
                voltage = 0.0
        self.voltage_v = voltage
        return can.Message(
            timestamp=now,
            arbitration_id=self._voltage.frame_id,
            is_extended_id=False,
            data=self._voltage.encode({"Voltage": voltage}),
        )

    def _status_frames(self, now: float) -> list[can.Message]:
        t = self.terms
        level = self.level_m
        clip = self._diagnostic
        status = {
            "State": int(self.state),
            "FaultNoLevel": int(level is None),
            "OutputLimited": int(t is not None and t.limited),
            "Mode": int(self.mode),
            "RxErrorCount": min(sum(self.counters.rejected.values()), self._rx_count_max),
            "ControlError": clip(self._status, "ControlError",
                                 0.0 if level is None else self.setpoint_m - level),
        }
        self.monitors.report(status)
        if t is None:
            terms1 = {"PTerm": 0.0, "ITerm": 0.0}
            terms2 = {"DTerm": 0.0, "Demand": 0.0}
        else:
            terms1 = {"PTerm": clip(self._terms1, "PTerm", t.p),
                      "ITerm": clip(self._terms1, "ITerm", t.i)}
            terms2 = {"DTerm": clip(self._terms2, "DTerm", t.d),
                      "Demand": clip(self._terms2, "Demand", t.demand)}
        return [
            can.Message(
                timestamp=now,
                arbitration_id=codec.frame_id,
                is_extended_id=False,
                data=codec.encode(values),
            )
            for codec, values in ((self._status, status), (self._terms1, terms1),
                                  (self._terms2, terms2))
        ]

    def _diagnostic(self, codec: pump_dbc.FrameCodec, signal: str, value: float) -> float:
        """A diagnostic value as the status frames can carry it: saturated at the DBC range
        (counted), never stopping the ECU."""
        value, clipped = codec.clip(signal, value)
        self.counters.diagnostics_clipped += clipped
        return value
