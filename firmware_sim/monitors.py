"""The pump ECU's fail-safe monitors: deadlines, plausibility, stuck level, high-high and the
model check, the state they put the ECU in, and the fault bits of its status frame.

Fail-safe (modelled on comma.ai's panda safety: a frame is invalid on a counter error, a
checksum error or a timeout). Only the ids the DBC says the ECU receives are looked at (the
rest are ignored and counted); a frame is used only if its length, E2E CRC and alive counter
pass. With ``MonitorConfig.enabled`` (the default) the ECU also watches:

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
FaultRxAuth               a LevelSetpoint frame failed its SecOC MAC              refused,
                                                                                 counted
FaultRxFreshness          a LevelSetpoint frame with a valid MAC whose freshness  refused,
                          is not newer than the last accepted one (a replay)     counted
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
(the model then starts again from the measured level). A latched fault clears only on a
LevelSetpoint frame
with Mode RESET (3), which also puts the ECU in STOP; if its condition still holds it latches
again at the next control cycle. A "good" frame passed length, CRC, counter (a skip counts:
the data is fresh) and, for the level, the range check. With ``enabled`` off the ECU is the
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
from dataclasses import dataclass
from enum import IntEnum, IntFlag

import pump_dbc
from nodekit.settings import SettingError, nonnegative, positive, setting, validate, whole
from pump_dbc import E2EStatus

from .counters import EcuCounters
from .safe import SAFE_HIGH_HIGH_M, SAFE_TANK_HEIGHT_M, UNSAFE_OPTION

__all__ = ["LATCHED", "EcuState", "Fault", "MonitorConfig", "Monitors", "TankModel"]


class EcuState(IntEnum):
    """``EcuStatus.State``."""

    INIT = 0  #: no valid level yet: 0 V
    RUN = 1
    DEGRADED = 2  #: the setpoint timed out: the last one is held
    FAILSAFE = 3  #: the level cannot be trusted or is high-high: 0 V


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


def _fraction(value: float) -> float:
    if not (math.isfinite(value) and 0 < value <= 1):
        raise ValueError(f"must be in (0, 1], got {value!r}")
    return value


@dataclass(frozen=True)
class TankModel:
    """The ECU's calibration of the tank, the paper's eq. (11): ``A dh/dt = omega / Kf - h /
    Rf``. All three finite and > 0 (checked by the ECU)."""

    area_m2: float = setting(doc="A, the tank's cross-section, m^2", check=positive)
    outlet_s_per_m2: float = setting(doc="Rf, the outlet's flow resistance, s/m^2", check=positive)
    kf_rad_per_m3: float = setting(
        doc="Kf, shaft angle per volume pumped (q_in = omega / Kf), rad/m^3", check=positive
    )

    def __post_init__(self) -> None:
        validate(self)

    @property
    def time_constant_s(self) -> float:
        """``A Rf``: the tank's own time constant."""
        return self.area_m2 * self.outlet_s_per_m2


@dataclass(frozen=True)
class MonitorConfig:
    """The ECU's fail-safe settings (see the module docstring for the table). The defaults
    never trip in the bench's normal runs: the paper preset peaks at 1.49 m (PI 10/10),
    frames come every 10 ms or faster, and the default voltage limit (the DBC's 200 kV) is
    never approached."""

    enabled: bool = setting(
        True, "the monitors below; false: E2E checks only (INIT until a level frame, then RUN)"
    )
    timeout_cycles: int = setting(
        5,
        "a deadline is this many of the frame's DBC cycle times (GenMsgCycleTime)",
        check=whole(1),
    )
    level_timeout_s: float | None = setting(
        None,
        "no good level frame for this long: FAILSAFE, s; none: timeout_cycles of "
        "TankLevel's cycle time",
        check=positive,
    )
    setpoint_timeout_s: float | None = setting(
        None,
        "no good setpoint frame for this long: DEGRADED, s; none: timeout_cycles of "
        "LevelSetpoint's cycle time",
        check=positive,
    )
    recovery_frames: int = setting(
        5, "consecutive good frames that clear a timeout or range fault", check=whole(1)
    )
    #: None by default: the paper's model has no walls, its level goes below 0 in an
    #: oscillation and the bench steps to 10 m.
    tank_height_m: float | None = setting(
        None,
        "the tank as the ECU knows it, m: plausible levels [-level_margin_m, it], "
        "setpoints [0, it]; none: NaN/inf only, but "
        f"{SAFE_TANK_HEIGHT_M:g} in real time unless {UNSAFE_OPTION}",
        check=positive,
    )
    level_margin_m: float = setting(
        0.05, "with a tank: a level below -margin is implausible, m", check=nonnegative
    )
    high_high_m: float | None = setting(
        None,
        "at or above this level: 0 V, latched until a RESET (FaultHighHigh), m; "
        f"setpoints must lie below it; none: off, but {SAFE_HIGH_HIGH_M:g} (or the tank's "
        f"height if lower) in real time unless {UNSAFE_OPTION}",
        check=positive,
    )
    stuck_time_s: float = setting(
        2.0, "a still level while the pump runs hard this long is a stuck sensor, s", check=positive
    )
    stuck_fraction: float = setting(
        0.5,
        "'runs hard': the command at or above this fraction of the ECU's maximum",
        check=_fraction,
    )
    stuck_tolerance_m: float | None = setting(
        None, "'still': within this, m; none: one Level step of the DBC", check=positive
    )
    tank_model: TankModel | None = setting(
        None,
        "the tank as the ECU knows it (eq. 11): arms the model check (FaultLevelModel) "
        "and the speed deadline (FaultSpeedTimeout); none: off",
    )
    model_tolerance_m: float = setting(
        0.2, "|level - model| above this is a residual, m", check=positive
    )
    model_time_s: float = setting(
        0.1, "a residual for this long: FaultLevelModel, s", check=positive
    )
    speed_timeout_s: float | None = setting(
        None,
        "with a tank model: no good speed frame for this long: DEGRADED, s; none: "
        "timeout_cycles of PumpSpeed's cycle time",
        check=positive,
    )

    def __post_init__(self) -> None:
        validate(self)
        if (
            self.tank_height_m is not None
            and self.high_high_m is not None
            and self.high_high_m > self.tank_height_m
        ):
            raise SettingError(
                "high_high_m",
                f"{self.high_high_m:g} m must not be above tank_height_m {self.tank_height_m:g} m",
            )


# -- the thresholds resolved against the DBC (the settings were checked by MonitorConfig) ---


def _deadline_ns(name: str, value: float | None, codec: pump_dbc.FrameCodec, cycles: int) -> int:
    """A frame's deadline: ``value`` s, or ``cycles`` of its DBC cycle time."""
    if value is None:
        cycle = pump_dbc.cycle_time_s(codec.message)
        if cycle is None:
            raise ValueError(
                f"ecu.monitors.{name}: {codec.message.name} has no cycle time in "
                "the DBC; give the timeout"
            )
        value = cycles * cycle
    return round(value * 1e9)


def _tank_limits(
    cfg: MonitorConfig,
) -> tuple[float | None, tuple[float, float], tuple[float, float]]:
    """High-high (None: off), the plausible levels and the setpoints AUTO accepts (both
    closed; high-high excluded from the setpoints)."""
    inf = math.inf
    tank = cfg.tank_height_m
    level_range = (-inf, inf) if tank is None else (-cfg.level_margin_m, tank)
    setpoint_range = (-inf if tank is None else 0.0, inf if tank is None else tank)
    return cfg.high_high_m, level_range, setpoint_range


class Monitors:
    """The monitors' thresholds, resolved against the DBC, and their state: what they saw of
    the frames the ECU accepted, the faults set, and the state the ECU runs in.

    ``voltage_max_v`` is the ECU's resolved output maximum (the stuck monitor's "runs
    hard"); ``counters`` is where the faults are counted."""

    def __init__(
        self,
        config: MonitorConfig,
        level: pump_dbc.FrameCodec,
        setpoint: pump_dbc.FrameCodec,
        speed: pump_dbc.FrameCodec,
        voltage_max_v: float,
        counters: EcuCounters,
    ) -> None:
        self._counters = counters
        cycles = config.timeout_cycles
        self.recovery_frames = config.recovery_frames
        self.level_timeout_ns = _deadline_ns(
            "level_timeout_s", config.level_timeout_s, level, cycles
        )
        self.setpoint_timeout_ns = _deadline_ns(
            "setpoint_timeout_s", config.setpoint_timeout_s, setpoint, cycles
        )
        #: High-high (None: off), the plausible levels and the setpoints AUTO accepts.
        self.high_high_m, self.level_range_m, self.setpoint_range_m = _tank_limits(config)
        self.stuck_ns = round(config.stuck_time_s * 1e9)
        fraction = config.stuck_fraction
        #: At or above this command the pump "runs hard"; None: never (no positive maximum).
        self.stuck_voltage_v = fraction * voltage_max_v if voltage_max_v > 0 else None
        tol = config.stuck_tolerance_m
        step = float(level.message.get_signal_by_name("Level").scale)
        # One step, and a hair more: two readings one step apart differ by a rounded float.
        self.stuck_tolerance_m = step * (1 + 1e-9) if tol is None else tol
        self.enabled = bool(config.enabled)
        model = config.tank_model
        #: The model check is armed (monitors on and a tank model given).
        self.model_on = self.enabled and model is not None
        if model is not None:
            #: the model's steady level per rad/s of pump speed, Rf / Kf, m s / rad
            self.model_gain_m_s = model.outlet_s_per_m2 / model.kf_rad_per_m3
            self.model_tau_s = model.time_constant_s
        self.model_tolerance_m = config.model_tolerance_m
        self.model_ns = round(config.model_time_s * 1e9)
        self.speed_timeout_ns = _deadline_ns(
            "speed_timeout_s", config.speed_timeout_s, speed, cycles
        )
        self._model_h: float | None = None  # the model's level at _model_t_ns (a stamp), m
        self._model_t_ns = 0
        self._model_decay = (0, 1.0)  # (hold in ns, exp(-hold / tau)) of the last hold
        #: The time stamp of the frame being handled, ns (set by the ECU with the model
        #: check on): the model's time is the frames' time stamps, not the step's, so an ECU
        #: slower than its sensors still integrates every speed sample.
        self.stamp_ns = 0
        self._speed_rad_s: float | None = None  # the last good speed (the model's input)
        self._residual: float | None = None  # level - model at the last good level frame
        self._residual_since_ns: int | None = None  # above the tolerance since
        self._speed_ok_ns: int | None = None
        self._speed_good_run = 0
        self.faults = Fault(0)  #: the active faults (conditions and latches)
        self._events = Fault(0)  # events since the last status frame
        #: A frame failed its CRC / repeated or skipped its counter since the last status frame.
        self.crc_error = False
        self.counter_error = False
        #: A command failed its MAC / was authentic but stale since the last status frame.
        self.auth_error = False
        self.freshness_error = False
        self._level_ok_ns: int | None = None  # when the last good level frame arrived
        self._setpoint_ok_ns: int | None = None
        self._level_good_run = 0  # consecutive good level frames
        self._setpoint_good_run = 0
        self._stuck_ref: tuple[float, int] | None = None  # (level, since) while running hard

    # -- counting -------------------------------------------------------------------------

    def _event(self, fault: Fault) -> None:
        """Report a fault once (the next status frame) and count it."""
        self._events |= fault
        key = fault.name or ""
        faults = self._counters.faults
        faults[key] = faults.get(key, 0) + 1

    def _raise(self, fault: Fault) -> None:
        """Set a persisting fault (counted once per time it trips)."""
        if not self.faults & fault:
            self.faults |= fault
            key = fault.name or ""
            faults = self._counters.faults
            faults[key] = faults.get(key, 0) + 1

    # -- the frames the ECU receives --------------------------------------------------------

    def refused(self, name: str, status: E2EStatus) -> None:
        """A ``name`` frame failed its E2E check with ``status``: reported in the next status
        frame; a level or setpoint frame ends the run of good ones."""
        self.crc_error |= status is E2EStatus.WRONG_CRC
        self.counter_error |= status is E2EStatus.REPEATED
        self.auth_error |= status is E2EStatus.AUTH_FAILED
        self.freshness_error |= status is E2EStatus.STALE_FRESHNESS
        if status is E2EStatus.WRONG_LENGTH:
            self._event(Fault.RX_LENGTH)
        if name == "TankLevel":
            self._level_good_run = 0
        elif name == "LevelSetpoint":
            self._setpoint_good_run = 0

    def level(self, level: float, now_ns: int) -> bool:
        """A TankLevel frame that passed its E2E check, at ``now_ns``: False if the value is
        implausible (not to be used)."""
        if not self.enabled:
            return True
        low, high = self.level_range_m
        if not (math.isfinite(level) and low <= level <= high):
            self._raise(Fault.LEVEL_RANGE)
            self._level_good_run = 0
            return False
        self._level_ok_ns = now_ns
        # With the model check, a level the model disagrees with is not a good frame:
        # it does not count towards clearing a level fault.
        if self.model_on and not self._compare_model(level):
            self._level_good_run = 0
        else:
            self._level_good_run += 1
        # (IntFlag arithmetic is slow Python: only when a fault is set at all)
        if self.faults and self._level_good_run >= self.recovery_frames:
            self.faults &= ~_RECOVERABLE
        return True

    def speed(self, speed: float, now_ns: int) -> bool:
        """A PumpSpeed frame, with the model check armed: the model moves on to its stamp with
        the speed going linearly from the last frame's value to this one's (a first-order
        hold: a zero-order hold would lag the tank by half a sensor period, 40 mm in PD
        10/5's kick). False if the value is not a number (not to be used)."""
        if not math.isfinite(speed):
            self._speed_good_run = 0
            return False
        h, last = self._model_h, self._speed_rad_s
        hold = self.stamp_ns - self._model_t_ns
        if h is not None and last is not None and hold > 0:
            # The exact solution of tau dh/dt = g omega - h for omega = w0 + k t over the
            # hold: h(t) = g (omega(t) - k tau) + (h0 - g (w0 - k tau)) exp(-t / tau).
            g, tau = self.model_gain_m_s, self.model_tau_s
            k_tau = (speed - last) * tau / (hold * 1e-9)
            self._model_h = g * (speed - k_tau) + (h - g * (last - k_tau)) * self._decay(hold)
            self._model_t_ns = self.stamp_ns
        self._speed_rad_s = speed
        self._speed_ok_ns = now_ns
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
        speed = self._speed_rad_s
        if speed is None or (self.faults and self.faults & Fault.SPEED_TIMEOUT):
            return True
        h, stamp = self._model_h, self.stamp_ns
        if h is None:
            self._model_h, self._model_t_ns = level, stamp
            h = level
        elif stamp > self._model_t_ns:
            steady = self.model_gain_m_s * speed
            h = steady + (h - steady) * self._decay(stamp - self._model_t_ns)
        self._residual = r = level - h
        return -self.model_tolerance_m <= r <= self.model_tolerance_m

    def bad_mode(self) -> None:
        """A LevelSetpoint frame with a mode the ECU does not know: it ends the good run."""
        self._setpoint_good_run = 0

    def setpoint(self, setpoint: float, auto: bool, now_ns: int) -> bool:
        """A LevelSetpoint frame with a known mode (``auto``: AUTO), at ``now_ns``: False if
        an AUTO setpoint is out of range (refused, reported once)."""
        if not self.enabled:
            return True
        low, high = self.setpoint_range_m
        if auto and not (
            math.isfinite(setpoint)
            and low <= setpoint <= high
            and (self.high_high_m is None or setpoint < self.high_high_m)
        ):
            self._setpoint_good_run = 0
            self._event(Fault.SETPOINT_RANGE)
            return False
        self._setpoint_ok_ns = now_ns
        self._setpoint_good_run += 1
        if self._setpoint_good_run >= self.recovery_frames:
            self.faults &= ~Fault.SETPOINT_TIMEOUT
        return True

    def reset(self) -> None:
        """A RESET frame: clear the latched faults; the model starts again from the level."""
        self.faults &= ~LATCHED
        self._stuck_ref = None
        self._model_h = self._residual = None

    # -- once per control cycle -------------------------------------------------------------

    def supervise(self, now_ns: int, level: float | None, voltage_v: float) -> EcuState:
        """Check deadlines, high-high and stuck level; the state this control cycle runs in.
        ``level``: the level in use (None: none yet); ``voltage_v``: the last command."""
        if not self.enabled:
            return EcuState.INIT if level is None else EcuState.RUN
        self._check_deadlines(now_ns)
        if self.model_on:
            self._check_model(now_ns)
        if level is not None and self.high_high_m is not None and level >= self.high_high_m:
            self._raise(Fault.HIGH_HIGH)
        self._check_stuck(now_ns, level, voltage_v)
        faults = self.faults
        if faults and faults & _FAILSAFE:
            return EcuState.FAILSAFE
        if level is None:
            return EcuState.INIT
        if faults and faults & _DEGRADED:
            return EcuState.DEGRADED
        return EcuState.RUN

    def _check_deadlines(self, now_ns: int) -> None:
        """The level's and the setpoint's deadlines (each from its first good frame on)."""
        if self._level_ok_ns is not None and now_ns - self._level_ok_ns > self.level_timeout_ns:
            if not self.faults & Fault.LEVEL_TIMEOUT:
                self._level_good_run = 0
            self._raise(Fault.LEVEL_TIMEOUT)
            self._residual = None  # stale with the level: the next good frame computes it
        if (
            self._setpoint_ok_ns is not None
            and now_ns - self._setpoint_ok_ns > self.setpoint_timeout_ns
        ):
            if not self.faults & Fault.SETPOINT_TIMEOUT:
                self._setpoint_good_run = 0
            self._raise(Fault.SETPOINT_TIMEOUT)

    def _check_stuck(self, now_ns: int, level: float | None, voltage_v: float) -> None:
        """A level that stays put for ``stuck_ns`` while the command is at ``stuck_voltage_v``
        or above (and no FAILSAFE fault is set)."""
        hard = self.stuck_voltage_v
        faults = self.faults  # (IntFlag arithmetic is slow: tested only when one is set)
        if level is None or hard is None or voltage_v < hard or (faults and faults & _FAILSAFE):
            self._stuck_ref = None
        elif self._stuck_ref is None or abs(level - self._stuck_ref[0]) > self.stuck_tolerance_m:
            self._stuck_ref = (level, now_ns)
        elif now_ns - self._stuck_ref[1] >= self.stuck_ns:
            self._raise(Fault.LEVEL_STUCK)

    def _check_model(self, now_ns: int) -> None:
        """The speed deadline (from the first good level on) and the residual's persistence."""
        if self._speed_ok_ns is None and self._level_ok_ns is not None:
            self._speed_ok_ns = self._level_ok_ns  # no speed yet: its deadline starts here
        if self._speed_ok_ns is not None and now_ns - self._speed_ok_ns > self.speed_timeout_ns:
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
        c = self._counters
        c.model_residual_max_m = max(c.model_residual_max_m, r)
        if r <= self.model_tolerance_m:
            self._residual_since_ns = None
        elif self._residual_since_ns is None:
            self._residual_since_ns = now_ns
        elif now_ns - self._residual_since_ns >= self.model_ns:
            self._raise(Fault.LEVEL_MODEL)

    # -- the status frame ---------------------------------------------------------------------

    def report(self, status: dict[str, float]) -> None:
        """Put the fault bits in ``status`` (EcuStatus' values) and forget the events."""
        status["FaultRxCrc"] = int(self.crc_error)
        status["FaultRxCounter"] = int(self.counter_error)
        status["FaultRxAuth"] = int(self.auth_error)
        status["FaultRxFreshness"] = int(self.freshness_error)
        # Plain ints: IntFlag arithmetic and iteration are slow Python, and this runs for
        # every status frame (each control cycle at 10 ms).
        latched = int(self.faults)
        bits = latched | int(self._events)
        for bit, signal in _FAULT_BITS:
            status[signal] = 1 if bits & bit else 0
        status["ResetNeeded"] = 1 if latched & _LATCHED_BITS else 0
        self.crc_error = self.counter_error = self.auth_error = self.freshness_error = False
        if self._events:
            self._events = _NO_FAULT
