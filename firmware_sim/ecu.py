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

from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import pump_dbc
from nodekit.ranges import volt_range
from nodekit.settings import finite, nonnegative, period, setting, validate
from pump_dbc import ACCEPTED, E2EStatus, secoc

from .counters import EcuCounters
from .fixed_pid import FixedPid, QFormat
from .monitors import EcuState, MonitorConfig, Monitors
from .pid import DerivativeOn, Pid, PidTerms
from .safe import SAFE_LIMITS_V, UNSAFE_OPTION

if TYPE_CHECKING:
    import can
    from cantools.database.can import Database

#: The ECU's task runs this long after the sensors' sampling instant unless told otherwise.
DEFAULT_PHASE_S = 0.001


def _q_format(value: str) -> str:
    return str(QFormat.parse(value))


__all__ = [
    "DEFAULT_PHASE_S",
    "EcuConfig",
    "EcuCounters",
    "Mode",
    "PumpEcu",
    "resolve_timing",
]


class Mode(IntEnum):
    """``LevelSetpoint.Mode``, what the tester asks for."""

    STOP = 0  #: 0 V, PID reset
    AUTO = 1  #: closed loop: the PID on the level error
    OPEN_LOOP = 2  #: the paper's uncontrolled system: voltage = setpoint x 1 V/m
    RESET = 3  #: clear the latched faults, then STOP (never the ECU's mode itself)


@dataclass(frozen=True)
class EcuConfig:
    """``[ecu]``: the ECU's calibration: the controller, when its task runs, its output
    limits and its monitors. ``resolve_timing`` gives the period and phase a run uses."""

    kp: float = setting(12.0, "proportional gain, V/m (the paper's PID 12/15/3)", check=finite)
    ki: float = setting(15.0, "integral gain, V/(m s)", check=finite)
    kd: float = setting(3.0, "derivative gain, V s/m", check=finite)
    period_s: float | None = setting(
        None,
        "control period, s; none: MotorVoltage's DBC cycle time (10 ms in pump.dbc)",
        check=period,
    )
    #: A phase after the sensors' sampling instant models a task that runs once the sample
    #: has arrived (in real time the sample cannot be used at the very instant it is taken).
    phase_s: float | None = setting(
        None,
        "when in its period the control task runs, after the sensors sample, s; none: "
        f"{DEFAULT_PHASE_S * 1e3:g} ms, or 0 where the period is {DEFAULT_PHASE_S * 1e3:g} ms "
        "or less",
        check=nonnegative,
    )
    derivative_on: DerivativeOn = setting(
        DerivativeOn.ERROR, "what the D term differentiates: error or measurement"
    )
    derivative_filter_s: float = setting(
        0.0, "the D term's low-pass time constant, s; 0: none", check=nonnegative
    )
    limits_v: tuple[float, float] | None = setting(
        None,
        "the PID's output limits (min, max), V, where its anti-windup acts; none: "
        "MotorVoltage.Voltage's DBC range (the ideal controller), but "
        f"{SAFE_LIMITS_V[0]:g},{SAFE_LIMITS_V[1]:g} (a 24 V pump) in real time unless "
        f"{UNSAFE_OPTION}",
        check=volt_range,
    )
    fixed_point: str | None = setting(
        None,
        "run the PID in integer arithmetic in this Q format: Q16.16 (int32, 16 "
        "fraction bits), Q24.8, Q8.8 (int16), ...; m + n = 16 or 32; none: floating point",
        check=_q_format,
    )
    monitors: MonitorConfig = setting(
        doc="the fail-safe monitors (firmware_sim.monitors)", factory=MonitorConfig
    )
    key_file: str | None = setting(
        None,
        "the SecOC key that authenticates LevelSetpoint: a file of 32 hex digits (AES-128); "
        f"none: ${secoc.KEY_ENV} in real time, a public fixed key in virtual time",
        check=secoc.check_key_file,
    )

    def __post_init__(self) -> None:
        validate(self)


def resolve_timing(config: EcuConfig, db: Database) -> tuple[float, float]:
    """(period, phase) in s that ``config`` gives on ``db``: the period as set or
    MotorVoltage's DBC cycle time; the phase as set or ``DEFAULT_PHASE_S`` (0 where the
    period is no longer). A ``ValueError`` if the DBC gives no period."""
    period_s = config.period_s
    if period_s is None:
        period_s = pump_dbc.cycle_time_s(db.get_message_by_name("MotorVoltage"))
        if period_s is None:
            raise ValueError(
                "ecu.period_s: MotorVoltage has no cycle time in the DBC; give the period"
            )
    phase_s = config.phase_s
    if phase_s is None:
        phase_s = DEFAULT_PHASE_S if period_s > DEFAULT_PHASE_S else 0.0
    return period_s, phase_s


@dataclass(frozen=True)
class _Outputs:
    """The control task's schedule and output limits, resolved against the DBC."""

    period_ns: int
    status_period_ns: int
    voltage_min_v: float
    voltage_max_v: float


def _resolve_outputs(
    config: EcuConfig,
    period_s_given: float,
    voltage: pump_dbc.FrameCodec,
    status: pump_dbc.FrameCodec,
) -> _Outputs:
    """The period (default: MotorVoltage's DBC cycle time), the status frames' period (their
    DBC cycle time, at least the period) and the voltage limits (default: the DBC range of
    MotorVoltage.Voltage, and within it); a ``ValueError`` saying what is wrong."""
    period_s = period_s_given
    period_ns = round(period_s * 1e9)
    status_s = pump_dbc.cycle_time_s(status.message) or period_s
    vmin, vmax = voltage.limits["Voltage"]
    low, high = (vmin, vmax) if config.limits_v is None else config.limits_v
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

    def __init__(self, db: Database, config: EcuConfig, *, key: bytes | None = None) -> None:
        """``key``: the SecOC key of LevelSetpoint; None: ``config.key_file``'s, else the
        public ``pump_dbc.secoc.VIRTUAL_TIME_KEY`` (a process passes the key it was given:
        ``firmware_sim.__main__``)."""
        self.config = config
        if key is None:
            key = (
                secoc.VIRTUAL_TIME_KEY
                if config.key_file is None
                else secoc.read_key_file(config.key_file)
            )
        c = {m.name: pump_dbc.FrameCodec(db, m.name, key=key) for m in db.messages}
        self._voltage = c["MotorVoltage"]
        self._status = c["EcuStatus"]
        self._terms1 = c["EcuPidTerms1"]
        self._terms2 = c["EcuPidTerms2"]
        period_s, phase_s = resolve_timing(config, db)
        out = _resolve_outputs(config, period_s, self._voltage, self._status)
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
                (
                    "PumpSpeed",
                    self._on_speed
                    if config.monitors.enabled and config.monitors.tank_model
                    else None,
                    "Speed",
                    "speed_rad_s",
                ),
                ("LevelSetpoint", self._on_setpoint, "", ""),
            )
        }
        for _, _, name, _, _ in self._rx.values():
            if not any("ECU" in s.receivers for s in c[name].message.signals):
                raise ValueError(
                    f"the DBC does not say the ECU receives {name}: no signal of "
                    "it lists ECU as a receiver"
                )
        self._command_rx = self._rx[c["LevelSetpoint"].frame_id][0]
        self._accepted = {entry[2]: 0 for entry in self._rx.values()}
        self.counters = EcuCounters(accepted=self._accepted)
        if isinstance(self.pid, FixedPid):
            self.counters.fixed_point_saturated = self.pid.saturations  # the same dict, live
        #: The fail-safe monitors, their thresholds and state (``firmware_sim.monitors``).
        self.monitors = Monitors(
            config.monitors,
            c["TankLevel"],
            c["LevelSetpoint"],
            c["PumpSpeed"],
            self.voltage_max_v,
            self.counters,
        )
        #: With the model check, a step's frames are handled in time-stamp order, PumpSpeed
        #: first among equals: a level is compared with the model at the speed sampled
        #: with it.
        self._speed_id = c["PumpSpeed"].frame_id
        #: The ids the ECU receives, as (id, extended) pairs: a runner on a real bus can
        #: filter the rest (on socketcan, in the kernel).
        self.rx_ids = frozenset((i, entry[0].codec.extended) for i, entry in self._rx.items())
        self.state = EcuState.INIT
        self.mode = Mode.STOP
        self.setpoint_m = 0.0
        self.level_m: float | None = None
        self.speed_rad_s: float | None = None
        self.voltage_v = 0.0
        self.terms: PidTerms | None = None
        self._now_ns = 0  # the instant being stepped (frames are stamped with it)
        if not phase_s < self.period_s:
            raise ValueError(
                f"ecu.phase_s: must be less than the period ({self.period_s:g} s), got {phase_s!r}"
            )
        self.phase_s = phase_s
        self._control_due_ns = self._status_due_ns = round(phase_s * 1e9)

    @property
    def command_freshness(self) -> int:
        """The freshness value of the last command accepted. A real ECU keeps it in
        non-volatile memory: an ECU that restarted from 0 would take a replay of any command
        sent since. Set it on a fresh ECU to restore it (``hilbench``'s ECU restarts do)."""
        return self._command_rx.last_freshness

    @command_freshness.setter
    def command_freshness(self, value: int) -> None:
        self._command_rx.last_freshness = int(value)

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
    # length, CRC and counter pass (pump_dbc.E2EReceiver), and a command (LevelSetpoint)
    # only if its SecOC MAC verifies with a freshness newer than the last one taken.
    # Everything else is counted.

    def _receive(self, inbox: list[can.Message]) -> None:
        rx = self._rx
        monitors = self.monitors
        model = monitors.model_on
        if model and len(inbox) > 1:
            speed_id = self._speed_id
            inbox = sorted(inbox, key=lambda m: (m.timestamp, m.arbitration_id != speed_id))
        for msg in inbox:
            entry = (
                None if msg.is_remote_frame or msg.is_error_frame else rx.get(msg.arbitration_id)
            )
            if entry is None or msg.is_extended_id != entry[0].codec.extended:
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
        return self._voltage.frame(self._voltage.encode({"Voltage": voltage}), now)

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
            "ControlError": clip(
                self._status, "ControlError", 0.0 if level is None else self.setpoint_m - level
            ),
        }
        self.monitors.report(status)
        if t is None:
            terms1 = {"PTerm": 0.0, "ITerm": 0.0}
            terms2 = {"DTerm": 0.0, "Demand": 0.0}
        else:
            terms1 = {
                "PTerm": clip(self._terms1, "PTerm", t.p),
                "ITerm": clip(self._terms1, "ITerm", t.i),
            }
            terms2 = {
                "DTerm": clip(self._terms2, "DTerm", t.d),
                "Demand": clip(self._terms2, "Demand", t.demand),
            }
        return [
            codec.frame(codec.encode(values), now)
            for codec, values in (
                (self._status, status),
                (self._terms1, terms1),
                (self._terms2, terms2),
            )
        ]

    def _diagnostic(self, codec: pump_dbc.FrameCodec, signal: str, value: float) -> float:
        """A diagnostic value as the status frames can carry it: saturated at the DBC range
        (counted), never stopping the ECU."""
        value, clipped = codec.clip(signal, value)
        self.counters.diagnostics_clipped += clipped
        return value
