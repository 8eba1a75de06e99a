"""The pump ECU application: receives level, speed and setpoint; runs the PID; drives the pump.

Like every node it is a step function (see ``plant_sim.node``): no clock, no bus. The control
task runs at ``period_s`` on an integer-nanosecond schedule starting at t = 0; the latest
accepted level frame is the measurement. Before any level frame has been accepted the ECU
stays in INIT and commands 0 V. Status frames go out at their DBC cycle time (or every
control cycle if that is slower).

Fail-safe (modelled on comma.ai's panda safety: a frame is invalid on a counter error, a
checksum error or a timeout). Only the ids the DBC says the ECU receives are looked at (the
rest are ignored and counted); a frame is used only if its length, E2E CRC and alive counter
pass. With ``EcuConfig.monitors`` on (the default) the ECU also watches:

========================  =====================================================  ============
monitor (EcuStatus bit)   condition                                              reaction
========================  =====================================================  ============
FaultLevelTimeout         no good TankLevel frame for ``level_timeout_s``         FAILSAFE
                          (default 5 x its DBC cycle time = 50 ms)
FaultLevelRange           a TankLevel value NaN or infinite; with a tank           FAILSAFE
                          (``tank_height_m``) also < -``level_margin_m``
                          (0.05 m) or > the tank height. The value is not used
FaultLevelStuck           the level within one Level step (``stuck_tolerance_m``)  FAILSAFE,
                          for ``stuck_time_s`` (2 s) while the command is at or    latched
                          above ``stuck_fraction`` (0.5) x ``voltage_max_v``
FaultHighHigh             a good level >= ``high_high_m`` (off by default)        FAILSAFE,
                                                                                 latched
FaultSetpointTimeout      no good LevelSetpoint frame for ``setpoint_timeout_s``  DEGRADED
                          (default 5 x its DBC cycle time = 500 ms), once one came
FaultLevelModel           with a tank model (``tank_model``): the level differs      FAILSAFE,
                          from the model's, driven by the measured pump speed,     latched
                          by more than ``model_tolerance_m`` (0.2 m) for
                          ``model_time_s`` (0.1 s): a frozen or drifting sensor
FaultSpeedTimeout         with a tank model: no good PumpSpeed frame for           DEGRADED
                          ``speed_timeout_s`` (default 5 x its DBC cycle time);
                          the model check is suspended until it recovers
FaultSetpointRange        an AUTO setpoint NaN/inf, with a tank outside [0,        refused,
                          height], or at/above high-high: the last one is kept   counted
FaultRxCrc/Counter/Length a frame failed its E2E CRC, repeated (or skipped) its   refused,
                          counter, or had the wrong length                       counted
========================  =====================================================  ============

The tank-dependent limits are off by default because the bench's plant (the paper's model)
has no walls: PD 10/5 at 20 ms behind a 25 ms wire drives its level below -0.05 m and the
actuator tests step to 10 m. Give ``tank_height_m`` and ``high_high_m`` for a real tank.

The state, evaluated at every control cycle in this order of priority:

==========  =====================================================  =========================
state       when                                                   output
==========  =====================================================  =========================
FAILSAFE    a latched fault (high-high, stuck, model), or a level  0 V; the PID is reset on
            fault (timeout, range) not yet cleared                 entry
INIT        no good level frame yet                                0 V
DEGRADED    the setpoint timed out and has not recovered: the      the last setpoint and
            last setpoint and mode are held; or the speed timed    mode, held; the mode's
            out (with a tank model): control goes on without the   output
            model check
RUN         otherwise                                              the mode's output
==========  =====================================================  =========================

Transitions: INIT -> RUN on the first good level frame. RUN/DEGRADED -> FAILSAFE at the
first control cycle at which a level fault is found: after a timeout the pump is at 0 V
within ``level_timeout_s + period_s`` of the last good level frame. A level fault (timeout,
range) clears after ``recovery_frames`` (5) consecutive good TankLevel frames (a rejected
or implausible one restarts the count); the setpoint timeout after ``recovery_frames``
consecutive good LevelSetpoint frames, the speed timeout after as many good PumpSpeed frames
(the model then starts again from the measured level). A latched fault clears only on a LevelSetpoint frame
with Mode RESET (3), which also puts the ECU in STOP; if its condition still holds it latches
again at the next control cycle. A "good" frame passed length, CRC, counter (a skip counts:
the data is fresh) and, for the level, the range check. With ``monitors`` off the ECU is the
bare one: INIT until a level frame, then RUN, E2E checks only.

The model check (analytical redundancy: the tachometer against the level sensor). The ECU
integrates the tank's equation (11), ``A dh/dt = omega / Kf - h / Rf``, exactly (zero-order
hold) over the PumpSpeed values it receives, starting from the first good level. The model
needs no level, so it keeps going while the level is lost; it is driven by the speed as it
arrives, so it lags the tank exactly as the level frames do (both come from the plant's
sampling instants through the same wire). The residual ``level - model`` stays within a few
millimetres in a normal run (measured: see the README) and grows at once when the level
sensor freezes, drifts or the tank overflows its model. Off unless ``tank_model`` is given:
it is a calibration of the plant the ECU drives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag

import can
import pump_dbc
from cantools.database.can import Database
from pump_dbc import ACCEPTED, E2EStatus

from nodekit.ranges import volt_range

from .fixed_pid import FixedPid, QFormat
from .pid import DerivativeOn, Pid, PidTerms

__all__ = [
    "LATCHED",
    "EcuConfig",
    "EcuCounters",
    "EcuState",
    "Fault",
    "Mode",
    "PumpEcu",
    "TankModel",
    "voltage_limits",
]


def voltage_limits(value: tuple[float, float]) -> tuple[float, float]:
    """Output limits ``(min, max)`` in V as floats, or a ``ValueError`` saying what is wrong
    (the caller names the setting): finite and ``min < max``. Whether they lie within the
    DBC's range is the ECU's check, once it has the DBC."""
    return volt_range(value)


class EcuState(IntEnum):
    """``EcuStatus.State``."""

    INIT = 0  #: no valid level yet: 0 V
    RUN = 1
    DEGRADED = 2  #: the setpoint timed out: the last one is held
    FAILSAFE = 3  #: the level cannot be trusted or is high-high: 0 V


class Mode(IntEnum):
    """``LevelSetpoint.Mode``, what the tester asks for."""

    STOP = 0  #: 0 V, PID reset
    AUTO = 1  #: closed loop: the PID on the level error
    OPEN_LOOP = 2  #: the paper's uncontrolled system: voltage = setpoint x 1 V/m
    RESET = 3  #: clear the latched faults, then STOP (never the ECU's mode itself)


class Fault(IntFlag):
    """The monitors' fault bits; ``.signal`` is the EcuStatus signal that carries each."""

    LEVEL_TIMEOUT = 1
    LEVEL_RANGE = 2
    LEVEL_STUCK = 4
    HIGH_HIGH = 8
    SETPOINT_TIMEOUT = 16
    SETPOINT_RANGE = 32
    RX_LENGTH = 64
    LEVEL_MODEL = 128
    SPEED_TIMEOUT = 256

    @property
    def signal(self) -> str:
        return _FAULT_SIGNALS[self]


_FAULT_SIGNALS = {
    Fault.LEVEL_TIMEOUT: "FaultLevelTimeout",
    Fault.LEVEL_RANGE: "FaultLevelRange",
    Fault.LEVEL_STUCK: "FaultLevelStuck",
    Fault.HIGH_HIGH: "FaultHighHigh",
    Fault.SETPOINT_TIMEOUT: "FaultSetpointTimeout",
    Fault.SETPOINT_RANGE: "FaultSetpointRange",
    Fault.RX_LENGTH: "FaultRxLength",
    Fault.LEVEL_MODEL: "FaultLevelModel",
    Fault.SPEED_TIMEOUT: "FaultSpeedTimeout",
}
#: (bit, EcuStatus signal) per fault, as plain ints for the status frame.
_FAULT_BITS = tuple((int(f), s) for f, s in _FAULT_SIGNALS.items())
_NO_FAULT = Fault(0)
#: Faults only a RESET frame clears.
LATCHED = Fault.LEVEL_STUCK | Fault.HIGH_HIGH | Fault.LEVEL_MODEL
_LATCHED_BITS = int(LATCHED)
#: Faults that put the ECU in FAILSAFE.
_FAILSAFE = Fault.LEVEL_TIMEOUT | Fault.LEVEL_RANGE | LATCHED
#: Events reported once, in the next status frame (the rest are conditions that persist).
_EVENTS = Fault.SETPOINT_RANGE | Fault.RX_LENGTH
#: Faults that clear after ``recovery_frames`` good level frames.
_RECOVERABLE = Fault.LEVEL_TIMEOUT | Fault.LEVEL_RANGE
#: Faults that put the ECU in DEGRADED (when none of _FAILSAFE is set).
_DEGRADED = Fault.SETPOINT_TIMEOUT | Fault.SPEED_TIMEOUT


@dataclass(frozen=True)
class TankModel:
    """The ECU's calibration of the tank, the paper's eq. (11): ``A dh/dt = omega / Kf - h /
    Rf``. All three finite and > 0 (checked by the ECU)."""

    area_m2: float  #: A, the tank's cross-section
    outlet_s_per_m2: float  #: Rf, the outlet's flow resistance
    kf_rad_per_m3: float  #: Kf, shaft angle per volume pumped (q_in = omega / Kf)

    @property
    def time_constant_s(self) -> float:
        """``A Rf``: the tank's own time constant."""
        return self.area_m2 * self.outlet_s_per_m2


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
    # -- fail-safe (see the module docstring for the table). The defaults never trip in the
    # bench's normal runs: the paper preset peaks at 1.49 m (PI 10/10), frames come every
    # 10 ms or faster, and the default voltage limit (the DBC's 200 kV) is never approached.
    #: The monitors below (off: E2E checks only, INIT/RUN, as before they existed).
    monitors: bool = True
    #: A deadline is this many of the frame's DBC cycle times (``GenMsgCycleTime``).
    timeout_cycles: int = 5
    level_timeout_s: float | None = None  #: default: timeout_cycles x TankLevel's cycle time
    setpoint_timeout_s: float | None = None  #: default: timeout_cycles x LevelSetpoint's
    recovery_frames: int = 5  #: consecutive good frames that clear a non-latched fault
    #: The tank, m: a level above it or below -``level_margin_m`` is implausible, a setpoint
    #: outside [0, it] is refused. None (the default: the paper's model has no walls, its
    #: level goes below 0 in an oscillation and the bench steps to 10 m): NaN/inf only.
    tank_height_m: float | None = None
    level_margin_m: float = 0.05  #: a level below -margin is implausible (with a tank)
    #: At or above it: 0 V, latched (FaultHighHigh); setpoints must lie below it. None: off.
    high_high_m: float | None = None
    stuck_time_s: float = 2.0  #: how long the level may stay put while the pump runs hard
    stuck_fraction: float = 0.5  #: "runs hard": command >= this x voltage_max_v (> 0 V)
    stuck_tolerance_m: float | None = None  #: "put": within this; default one Level step
    #: The tank as the ECU knows it: arms the model check (FaultLevelModel) and the speed
    #: deadline (FaultSpeedTimeout). None (the default): off.
    tank_model: TankModel | None = None
    model_tolerance_m: float = 0.2  #: |level - model| above this is a residual
    model_time_s: float = 0.1  #: for this long: FaultLevelModel
    speed_timeout_s: float | None = None  #: default: timeout_cycles x PumpSpeed's cycle time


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
        period_s = config.period_s
        if period_s is None:
            period_s = pump_dbc.cycle_time_s(self._voltage.message)
        if period_s is None or not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"ECU period must be a positive number of seconds, got {period_s!r}")
        self.period_ns = round(period_s * 1e9)
        if self.period_ns <= 0:
            raise ValueError(f"ECU period must be at least 1 ns, got {period_s!r} s")
        self.period_s = self.period_ns * 1e-9
        status_s = pump_dbc.cycle_time_s(self._status.message) or period_s
        self._rx_count_max = int(self._status.limits["RxErrorCount"][1])  # saturates there
        self.status_period_ns = max(round(status_s * 1e9), self.period_ns)
        vmin, vmax = self._voltage.limits["Voltage"]
        self.voltage_min_v = vmin if config.voltage_min_v is None else config.voltage_min_v
        self.voltage_max_v = vmax if config.voltage_max_v is None else config.voltage_max_v
        if not (vmin <= self.voltage_min_v < self.voltage_max_v <= vmax):
            raise ValueError(
                f"ECU voltage limits [{self.voltage_min_v:g}, {self.voltage_max_v:g}] V must "
                f"satisfy min < max within MotorVoltage.Voltage's DBC range [{vmin:g}, {vmax:g}]"
            )
        self.pid: Pid | FixedPid
        if config.fixed_point is None:
            self.pid = Pid(
                config.kp,
                config.ki,
                config.kd,
                derivative_on=config.derivative_on,
                derivative_filter_s=config.derivative_filter_s,
                output_min=self.voltage_min_v,
                output_max=self.voltage_max_v,
            )
        else:
            self.pid = FixedPid(
                config.kp,
                config.ki,
                config.kd,
                fmt=QFormat.parse(config.fixed_point),
                dt_s=self.period_s,
                derivative_on=config.derivative_on,
                derivative_filter_s=config.derivative_filter_s,
                output_min=self.voltage_min_v,
                output_max=self.voltage_max_v,
            )
        # Only what the DBC says the ECU receives, by id: (receiver, handler, message,
        # signal, attribute). A measurement's value goes to the attribute; a command has a
        # handler that may refuse it.
        self._rx = {
            c[name].frame_id: (pump_dbc.E2EReceiver(c[name]), handler, name, signal, attribute)
            for name, handler, signal, attribute in (
                ("TankLevel", self._on_level, "Level", "level_m"),
                ("PumpSpeed", self._on_speed if config.monitors and config.tank_model
                 else None, "Speed", "speed_rad_s"),
                ("LevelSetpoint", self._on_setpoint, "", ""),
            )
        }
        for _, _, name, _, _ in self._rx.values():
            if not any("ECU" in s.receivers for s in c[name].message.signals):
                raise ValueError(f"the DBC does not say the ECU receives {name}: no signal of "
                                 "it lists ECU as a receiver")
        self._setup_monitors(c["TankLevel"], c["LevelSetpoint"], c["PumpSpeed"])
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
        self._accepted = {entry[2]: 0 for entry in self._rx.values()}
        self.counters = EcuCounters(accepted=self._accepted)
        if isinstance(self.pid, FixedPid):
            self.counters.fixed_point_saturated = self.pid.saturations  # the same dict, live
        self._fault_crc = False
        self._fault_counter = False
        if not (math.isfinite(config.phase_s) and 0 <= config.phase_s < self.period_s):
            raise ValueError(
                f"ECU phase must be in [0, period) = [0, {self.period_s}) s, got {config.phase_s!r}"
            )
        self._control_due_ns = self._status_due_ns = round(config.phase_s * 1e9)

    def _setup_monitors(self, level: pump_dbc.FrameCodec, setpoint: pump_dbc.FrameCodec,
                        speed: pump_dbc.FrameCodec) -> None:
        """Check the fail-safe settings (a ``ValueError`` naming the field) and arm them."""
        cfg = self.config

        def positive(name: str, value: float) -> float:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ECU {name} must be a finite number > 0, got {value!r}")
            return float(value)

        def whole(name: str, value: int) -> int:
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"ECU {name} must be a whole number >= 1, got {value!r}")
            return value

        cycles = whole("timeout_cycles", cfg.timeout_cycles)
        self.recovery_frames = whole("recovery_frames", cfg.recovery_frames)

        def deadline(name: str, value: float | None, codec: pump_dbc.FrameCodec) -> int:
            if value is None:
                cycle = pump_dbc.cycle_time_s(codec.message)
                if cycle is None:
                    raise ValueError(f"ECU {name}: {codec.message.name} has no cycle time in "
                                     "the DBC; give the timeout")
                value = cycles * cycle
            return round(positive(name, value) * 1e9)

        self.level_timeout_ns = deadline("level_timeout_s", cfg.level_timeout_s, level)
        self.setpoint_timeout_ns = deadline("setpoint_timeout_s", cfg.setpoint_timeout_s, setpoint)
        margin = cfg.level_margin_m
        if not (isinstance(margin, (int, float)) and math.isfinite(margin) and margin >= 0):
            raise ValueError(f"ECU level_margin_m must be a finite number >= 0, got {margin!r}")
        inf = math.inf
        tank = None if cfg.tank_height_m is None else positive("tank_height_m", cfg.tank_height_m)
        self.high_high_m = (None if cfg.high_high_m is None
                            else positive("high_high_m", cfg.high_high_m))
        if tank is not None and self.high_high_m is not None and self.high_high_m > tank:
            raise ValueError(f"ECU high_high_m {self.high_high_m:g} m must not be above "
                             f"tank_height_m {tank:g} m")
        #: The plausible levels and the setpoints AUTO accepts (closed; high-high excluded).
        self.level_range_m = (-inf, inf) if tank is None else (-float(margin), tank)
        self.setpoint_range_m = (-inf if tank is None else 0.0, inf if tank is None else tank)
        self.stuck_ns = round(positive("stuck_time_s", cfg.stuck_time_s) * 1e9)
        fraction = positive("stuck_fraction", cfg.stuck_fraction)
        if fraction > 1:
            raise ValueError(f"ECU stuck_fraction must be in (0, 1], got {fraction!r}")
        #: At or above this command the pump "runs hard"; None: never (no positive maximum).
        self.stuck_voltage_v = fraction * self.voltage_max_v if self.voltage_max_v > 0 else None
        tol = cfg.stuck_tolerance_m
        step = float(level.message.get_signal_by_name("Level").scale)
        # One step, and a hair more: two readings one step apart differ by a rounded float.
        self.stuck_tolerance_m = (step * (1 + 1e-9) if tol is None
                                  else positive("stuck_tolerance_m", tol))
        self.monitors = bool(cfg.monitors)
        model = cfg.tank_model
        #: The model check is armed (monitors on and a tank model given).
        self.model_on = self.monitors and model is not None
        if model is not None:
            tau = positive("tank_model.area_m2", model.area_m2) * positive(
                "tank_model.outlet_s_per_m2", model.outlet_s_per_m2)
            #: the model's steady level per rad/s of pump speed, Rf / Kf, m s / rad
            self.model_gain_m_s = model.outlet_s_per_m2 / positive(
                "tank_model.kf_rad_per_m3", model.kf_rad_per_m3)
            self.model_tau_s = tau
        self.model_tolerance_m = positive("model_tolerance_m", cfg.model_tolerance_m)
        self.model_ns = round(positive("model_time_s", cfg.model_time_s) * 1e9)
        self.speed_timeout_ns = deadline("speed_timeout_s", cfg.speed_timeout_s, speed)
        self._model_h: float | None = None  # the model's level at _model_t_ns (a stamp), m
        self._model_t_ns = 0
        self._model_decay = (0, 1.0)  # (hold in ns, exp(-hold / tau)) of the last hold
        #: With the model check, a step's frames are handled in time-stamp order, PumpSpeed
        #: first among equals: a level is compared with the model at the speed sampled
        #: with it. The model's time is the frames' time stamps (``_stamp_ns``), not the
        #: step's: an ECU slower than its sensors still integrates every speed sample.
        self._speed_id = speed.frame_id
        self._stamp_ns = 0
        self._residual: float | None = None  # level - model at the last good level frame
        self._residual_since_ns: int | None = None  # above the tolerance since
        self._speed_ok_ns: int | None = None
        self._speed_good_run = 0
        self.faults = Fault(0)  #: the active faults (conditions and latches)
        self._events = Fault(0)  # events since the last status frame
        self._level_ok_ns: int | None = None  # when the last good level frame arrived
        self._setpoint_ok_ns: int | None = None
        self._level_good_run = 0  # consecutive good level frames
        self._setpoint_good_run = 0
        self._stuck_ref: tuple[float, int] | None = None  # (level, since) while running hard
        self._now_ns = 0  # the instant being stepped (frames are stamped with it)

    # -- the node interface ---------------------------------------------------------------

    def next_deadline(self) -> float:
        return self._control_due_ns * 1e-9

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        rx = self._rx
        self._now_ns = now_ns = round(now * 1e9)
        model = self.model_on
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
                self._fault_crc |= status is E2EStatus.WRONG_CRC
                self._fault_counter |= status is E2EStatus.REPEATED
                if status is E2EStatus.WRONG_LENGTH:
                    self._event(Fault.RX_LENGTH)
                if name == "TankLevel":
                    self._level_good_run = 0
                elif name == "LevelSetpoint":
                    self._setpoint_good_run = 0
                self._reject(name, status.value)
                continue
            if status is E2EStatus.OK_SOME_LOST:
                self._fault_counter = True
            values = receiver.codec.decode(msg.data)
            if model:  # the model runs on the frames' time stamps: the sensors' time base
                self._stamp_ns = round(msg.timestamp * 1e9)
            if handler is None:  # a measurement: keep its value (the common case, inline)
                setattr(self, attribute, values[signal])
            elif not handler(values):
                continue
            self._accepted[name] += 1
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

    def _reject(self, name: str, reason: str) -> None:
        key = f"{name}:{reason}"
        self.counters.rejected[key] = self.counters.rejected.get(key, 0) + 1

    def _event(self, fault: Fault) -> None:
        """Report a fault once (the next status frame) and count it."""
        self._events |= fault
        key = fault.name or ""
        self.counters.faults[key] = self.counters.faults.get(key, 0) + 1

    def _raise(self, fault: Fault) -> None:
        """Set a persisting fault (counted once per time it trips)."""
        if not self.faults & fault:
            self.faults |= fault
            key = fault.name or ""
            self.counters.faults[key] = self.counters.faults.get(key, 0) + 1

    def _on_level(self, values: dict[str, float]) -> bool:
        level = values["Level"]
        if self.monitors:
            low, high = self.level_range_m
            if not (math.isfinite(level) and low <= level <= high):
                self._raise(Fault.LEVEL_RANGE)
                self._level_good_run = 0
                self._reject("TankLevel", "out_of_range")
                return False
            self._level_ok_ns = self._now_ns
            # With the model check, a level the model disagrees with is not a good frame:
            # it does not count towards clearing a level fault.
            if self.model_on and not self._compare_model(level):
                self._level_good_run = 0
            else:
                self._level_good_run += 1
            # (IntFlag arithmetic is slow Python: only when a fault is set at all)
            if self.faults and self._level_good_run >= self.recovery_frames:
                self.faults &= ~_RECOVERABLE
        self.level_m = level
        return True

    def _on_speed(self, values: dict[str, float]) -> bool:
        """A speed frame, with the model check armed: the model moves on to now with the
        speed going linearly from the last frame's value to this one's (a first-order hold:
        a zero-order hold would lag the tank by half a sensor period, 40 mm in PD 10/5's
        kick)."""
        speed = values["Speed"]
        if not math.isfinite(speed):
            self._speed_good_run = 0
            self._reject("PumpSpeed", "out_of_range")
            return False
        h, last = self._model_h, self.speed_rad_s
        hold = self._stamp_ns - self._model_t_ns
        if h is not None and last is not None and hold > 0:
            # The exact solution of tau dh/dt = g omega - h for omega = w0 + k t over the
            # hold: h(t) = g (omega(t) - k tau) + (h0 - g (w0 - k tau)) exp(-t / tau).
            g, tau = self.model_gain_m_s, self.model_tau_s
            k_tau = (speed - last) * tau / (hold * 1e-9)
            self._model_h = g * (speed - k_tau) + (h - g * (last - k_tau)) * self._decay(hold)
            self._model_t_ns = self._stamp_ns
        self.speed_rad_s = speed
        self._speed_ok_ns = self._now_ns
        self._speed_good_run += 1
        if self.faults and self._speed_good_run >= self.recovery_frames:
            self.faults &= ~Fault.SPEED_TIMEOUT
        return True

    def _decay(self, hold_ns: int) -> float:
        """``exp(-hold / tau)``, cached for the last hold (the sensor period, in a run)."""
        cached, decay = self._model_decay
        if hold_ns != cached:
            decay = math.exp(-hold_ns * 1e-9 / self.model_tau_s)
            self._model_decay = (hold_ns, decay)
        return decay

    def _compare_model(self, level: float) -> bool:
        """A good level frame: the residual against the model at its stamp (the model starts here
        if it is not running: the first level, after a RESET or once the speed is back).
        Past the last speed frame the model holds its speed. False if the residual is
        above the tolerance."""
        speed = self.speed_rad_s
        if speed is None or (self.faults and self.faults & Fault.SPEED_TIMEOUT):
            return True
        h, stamp = self._model_h, self._stamp_ns
        if h is None:
            self._model_h, self._model_t_ns = level, stamp
            h = level
        elif stamp > self._model_t_ns:
            steady = self.model_gain_m_s * speed
            h = steady + (h - steady) * self._decay(stamp - self._model_t_ns)
        self._residual = r = level - h
        return -self.model_tolerance_m <= r <= self.model_tolerance_m

    def _on_setpoint(self, values: dict[str, float]) -> bool:
        try:
            mode = Mode(int(values["Mode"]))
        except ValueError:
            self._setpoint_good_run = 0
            self._reject("LevelSetpoint", "bad_mode")
            return False
        setpoint = values["Setpoint"]
        low, high = self.setpoint_range_m
        if self.monitors and mode is Mode.AUTO and not (
                math.isfinite(setpoint) and low <= setpoint <= high
                and (self.high_high_m is None or setpoint < self.high_high_m)):
            self._setpoint_good_run = 0
            self._event(Fault.SETPOINT_RANGE)
            self._reject("LevelSetpoint", "setpoint_range")
            return False
        if self.monitors:
            self._setpoint_ok_ns = self._now_ns
            self._setpoint_good_run += 1
            if self._setpoint_good_run >= self.recovery_frames:
                self.faults &= ~Fault.SETPOINT_TIMEOUT
        if mode is Mode.RESET:
            self.faults &= ~LATCHED
            self._stuck_ref = None
            self._model_h = self._residual = None  # the model starts again from the level
            self.counters.resets += 1
            mode = Mode.STOP
        if mode is not self.mode:
            self.pid.reset()  # a fresh start in the new mode: no integral carried over
        self.mode = mode
        self.setpoint_m = setpoint
        return True

    # -- the monitors, once per control cycle ---------------------------------------------

    def _supervise(self, now_ns: int) -> EcuState:
        """Check deadlines, high-high and stuck level; the state this control cycle runs in."""
        level = self.level_m
        if not self.monitors:
            return EcuState.INIT if level is None else EcuState.RUN
        if self._level_ok_ns is not None and now_ns - self._level_ok_ns > self.level_timeout_ns:
            if not self.faults & Fault.LEVEL_TIMEOUT:
                self._level_good_run = 0
            self._raise(Fault.LEVEL_TIMEOUT)
            self._residual = None  # stale with the level: the next good frame computes it
        if (self._setpoint_ok_ns is not None
                and now_ns - self._setpoint_ok_ns > self.setpoint_timeout_ns):
            if not self.faults & Fault.SETPOINT_TIMEOUT:
                self._setpoint_good_run = 0
            self._raise(Fault.SETPOINT_TIMEOUT)
        if self.model_on:
            self._supervise_model(now_ns)
        if level is not None and self.high_high_m is not None and level >= self.high_high_m:
            self._raise(Fault.HIGH_HIGH)
        hard = self.stuck_voltage_v
        faults = self.faults  # (IntFlag arithmetic is slow: tested only when one is set)
        if level is None or hard is None or self.voltage_v < hard or (faults and faults & _FAILSAFE):
            self._stuck_ref = None
        elif self._stuck_ref is None or abs(level - self._stuck_ref[0]) > self.stuck_tolerance_m:
            self._stuck_ref = (level, now_ns)
        elif now_ns - self._stuck_ref[1] >= self.stuck_ns:
            self._raise(Fault.LEVEL_STUCK)
        faults = self.faults
        if faults and faults & _FAILSAFE:
            return EcuState.FAILSAFE
        if level is None:
            return EcuState.INIT
        if faults and faults & _DEGRADED:
            return EcuState.DEGRADED
        return EcuState.RUN

    def _supervise_model(self, now_ns: int) -> None:
        """The speed deadline (from the first good level on) and the residual's persistence."""
        if self._speed_ok_ns is None and self._level_ok_ns is not None:
            self._speed_ok_ns = self._level_ok_ns  # no speed yet: its deadline starts here
        if (self._speed_ok_ns is not None
                and now_ns - self._speed_ok_ns > self.speed_timeout_ns):
            if not self.faults & Fault.SPEED_TIMEOUT:
                self._speed_good_run = 0
            self._raise(Fault.SPEED_TIMEOUT)
            self._model_h = self._residual = None  # restarts once the speed is back
        r = self._residual
        faults = self.faults
        if r is None or (faults and faults & Fault.LEVEL_MODEL):
            # Nothing to compare (no model, or no level frame since the level was lost), or
            # already latched.
            self._residual_since_ns = None
            return
        r = abs(r)
        c = self.counters
        c.model_residual_max_m = max(c.model_residual_max_m, r)
        if r <= self.model_tolerance_m:
            self._residual_since_ns = None
        elif self._residual_since_ns is None:
            self._residual_since_ns = now_ns
        elif now_ns - self._residual_since_ns >= self.model_ns:
            self._raise(Fault.LEVEL_MODEL)

    # -- the control task -----------------------------------------------------------------

    def _control(self, now: float) -> can.Message:
        self.counters.control_cycles += 1
        self.terms = None
        state = self._supervise(round(now * 1e9))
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
            "FaultRxCrc": int(self._fault_crc),
            "FaultRxCounter": int(self._fault_counter),
            "OutputLimited": int(t is not None and t.limited),
            "Mode": int(self.mode),
            "RxErrorCount": min(sum(self.counters.rejected.values()), self._rx_count_max),
            "ControlError": clip(self._status, "ControlError",
                                 0.0 if level is None else self.setpoint_m - level),
        }
        # Plain ints: IntFlag arithmetic and iteration are slow Python, and this runs for
        # every status frame (each control cycle at 10 ms).
        latched = int(self.faults)
        bits = latched | int(self._events)
        for bit, signal in _FAULT_BITS:
            status[signal] = 1 if bits & bit else 0
        status["ResetNeeded"] = 1 if latched & _LATCHED_BITS else 0
        self._fault_crc = self._fault_counter = False
        if self._events:
            self._events = _NO_FAULT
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
