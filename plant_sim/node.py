"""The plant's CAN node: takes voltage frames, sends level and speed frames.

A node is a step function with no clock and no bus of its own: the runtime calls
``step(now, inbox)`` at (or after) ``next_deadline()`` with the frames received since the
last call, and sends what it returns. Times are seconds on the runtime's time base; the
sample schedules are kept in integer nanoseconds so that instants that coincide in theory
(a 1 ms sensor and a 10 ms ECU at t = 0.3 s) coincide exactly.
"""

from __future__ import annotations

from collections.abc import Callable

import can
import numpy as np
from cantools.database.can import Database
from numpy.typing import NDArray

import pump_dbc
from pump_dbc import ACCEPTED

from .config import ActuatorConfig, SensorConfig, TankConfig
from .counters import PlantCounters
from .model import EMPTY, FREE, FULL, PumpTankModel, PumpTankParams, hold_with_limits
from .power import NEVER_NS, PowerStage
from .sensors import LevelSensor

__all__ = ["PlantCounters", "PlantNode", "Probe"]

#: Called with the first of ``k`` consecutive probe instants (s) and the true state at
#: each, shape ``(k, 3)``: a row ``[i, omega, h]`` (A, rad/s, m) per instant, one probe
#: period apart. Batches follow each other without gaps from t = 0, so the n-th row
#: overall is at ``n * probe_period_s``. The rows stay valid (the plant never writes into
#: them). The harness records the true level so.
Probe = Callable[[float, NDArray[np.float64]], None]


_CAPTURE = float("nan")  # a frozen sensor's value before its first frozen sample (by identity)


def _ns(seconds: float, what: str) -> int:
    ns = round(seconds * 1e9)
    if ns <= 0:
        raise ValueError(f"{what} must be positive, got {seconds!r} s")
    return ns


class PlantNode:
    """Motor, tank, level sensor and tachometer behind one CAN node."""

    name = "plant"

    def __init__(
        self,
        db: Database,
        *,
        params: PumpTankParams | None = None,
        sensors: SensorConfig | None = None,
        tank: TankConfig | None = None,
        actuator: ActuatorConfig | None = None,
        probe_period_s: float | None = None,
        probe: Probe | None = None,
    ) -> None:
        """The plant as its sections say (None: the section's defaults; ``plant_sim.config``
        states and checks each setting). Sensor periods the sections leave None are the DBC
        cycle times of ``TankLevel`` and ``PumpSpeed``.

        ``probe`` is called every ``probe_period_s`` (default: the level period) with the
        true state; it only observes, so it does not change what goes on the bus.

        ``actuator``: the motor's supply and the pump driver's watchdog, the power stage
        (``plant_sim.power.PowerStage`` says what each does). ``sensors.level``: noise and an
        ADC between the true level and the frame (default: none, the frame carries the true
        level at the DBC's resolution).

        ``tank.height_m``: the tank's top H. The level never exceeds it: while the inflow
        exceeds the outflow at H (``omega / Kf > H / Rf``) the excess spills, counted in
        ``counters.spilled_m3`` and ``overflow_s``. ``tank.floor``: the level never goes
        below 0 (an empty tank; the outflow ``h / Rf`` is 0 there, so only a pump running
        backwards, ``omega < 0``, would drive it negative: it is held at 0, ``empty_s``).
        Both off (the paper's tank): the linear model, unchanged. The limits are exact to
        the nanosecond, the spill too (``plant_sim.model.hold_with_limits``). What is not
        seen: a level that crosses a limit and comes back within one hold (at most a probe
        period, or the time between two frames, whichever is shorter).
        """
        sensors = sensors or SensorConfig()
        tank = tank or TankConfig()
        self.counters = PlantCounters()
        #: The supply and the driver's watchdog (``plant_sim.power``).
        self.power = PowerStage(actuator or ActuatorConfig(), self.counters)
        self.model = PumpTankModel(params)
        #: The tank's top, m (None: no top), and whether it has a floor at 0.
        self.tank_height_m = tank.height_m
        self.level_floor = tank.floor
        self._limited = tank.height_m is not None or tank.floor
        #: The tank: FREE, FULL (at the top, spilling) or EMPTY (at the floor).
        self._mode = FREE
        self._overflow_ns = 0
        self._empty_ns = 0
        self._db = db
        self._level = pump_dbc.FrameCodec(db, "TankLevel")
        self._speed = pump_dbc.FrameCodec(db, "PumpSpeed")
        voltage = pump_dbc.FrameCodec(db, "MotorVoltage")
        self._voltage_id = voltage.frame_id
        self._voltage_extended = voltage.extended
        #: The ids the plant receives, as (id, extended) pairs (for a runner's bus filter).
        self.rx_ids = frozenset({(voltage.frame_id, voltage.extended)})
        self._voltage_rx = pump_dbc.E2EReceiver(voltage)
        level_s = sensors.level_period_s or pump_dbc.cycle_time_s(self._level.message)
        speed_s = sensors.speed_period_s or pump_dbc.cycle_time_s(self._speed.message)
        if level_s is None or speed_s is None:
            raise ValueError("the DBC gives no cycle time for TankLevel/PumpSpeed: set the periods")
        self.level_period_ns = _ns(level_s, "level sensor period")
        self.speed_period_ns = _ns(speed_s, "speed sensor period")
        self.probe_period_ns = _ns(probe_period_s or level_s, "probe period")
        self._probe = probe
        self.level_sensor = sensors.level
        self._read_level = None if sensors.level.ideal else LevelSensor(sensors.level).read
        # The sensors: (codec, signal, state row, period in ns), and their next due instants
        # (ns); both start at t = 0.
        self._sensors = (
            (self._level, "Level", 2, self.level_period_ns),
            (self._speed, "Speed", 1, self.speed_period_ns),
        )
        self._due = [0, 0]
        #: A stuck sensor (``freeze_sensor``): per sensor, None (live), ``_CAPTURE`` (frozen
        #: from its next sample on) or the value it keeps sending; and the frozen samples sent.
        self._frozen: list[float | None] = [None, None]
        self.frozen_samples = {"TankLevel": 0, "PumpSpeed": 0}
        # The probe needs no steps of its own: _advance_to stops at each probe instant.
        self._probe_due_ns = 0 if probe is not None else NEVER_NS
        self._stack: NDArray[np.float64] | None = None
        self._hold_matrix = self.model.hold_matrix_ns
        # The state and the held voltage in one vector [i, omega, h, V]: a hold is then one
        # product with the model's augmented matrix exponential.
        self.z: NDArray[np.float64] = np.zeros(4)
        self.t_ns = 0  # the time the state refers to, ns

    def next_deadline(self) -> float:
        return min(self._due) * 1e-9

    # -- faults a test bench injects (off unless called) ----------------------------------

    def sends(self, message: str) -> bool:
        """Whether ``message`` is one of the sensor frames this node sends."""
        return message in self.frozen_samples

    def freeze_sensor(self, message: str, frozen: bool) -> None:
        """A stuck sensor: while ``frozen``, the sensor behind ``message`` (``TankLevel`` or
        ``PumpSpeed``) keeps sending the value of its first sample after the freeze (frames
        stay well formed: counter and CRC are right). ``frozen=False`` makes it live again."""
        k = 0 if message == "TankLevel" else 1 if message == "PumpSpeed" else None
        if k is None:
            raise ValueError(f"the plant has no sensor behind {message!r}")
        if not frozen:
            self._frozen[k] = None
        elif self._frozen[k] is None:
            self._frozen[k] = _CAPTURE

    def reboot(self, now: float) -> None:
        """The plant's CAN node restarts at ``now`` (the physics do not: the tank keeps its
        water and the motor the voltage last applied): its alive counters start again at 0,
        the voltage frames' counter is forgotten, frozen sensors are live again, and both
        sensors sample from ``now`` on. The driver's watchdog (``actuator.timeout_s``) is
        hardware of the power stage, not of the CAN node: it runs on, from the last frame
        accepted before the restart."""
        self._level = pump_dbc.FrameCodec(self._db, "TankLevel")
        self._speed = pump_dbc.FrameCodec(self._db, "PumpSpeed")
        self._voltage_rx = pump_dbc.E2EReceiver(self._voltage_rx.codec)
        self._sensors = (
            (self._level, "Level", 2, self.level_period_ns),
            (self._speed, "Speed", 1, self.speed_period_ns),
        )
        now_ns = round(now * 1e9)
        self._due = [now_ns, now_ns]
        self._frozen = [None, None]

    @property
    def x(self) -> NDArray[np.float64]:
        """The state ``[i, omega, h]`` (A, rad/s, m) at ``t``."""
        return self.z[:3]

    @property
    def u_v(self) -> float:
        """The voltage being held, V."""
        return float(self.z[3])

    @property
    def commanded_v(self) -> float:
        """The voltage the last accepted frame asked for, V."""
        return self.power.commanded_v

    @property
    def supply_v(self) -> tuple[float, float] | None:
        """The motor's supply ``(min, max)``, V; None: any command applies."""
        return self.power.supply_v

    @property
    def voltage_timeout_s(self) -> float | None:
        """The driver's watchdog timeout, s; None: the last voltage is held forever."""
        return self.power.voltage_timeout_s

    def _advance_to(self, t_ns: int) -> None:
        """Hold the voltage from ``t_ns`` to ``t``, reporting each probe instant on the way."""
        if t_ns > self.power.off_ns:  # the driver's watchdog switches off on the way
            self._switch_off()
        if self._limited:
            self._advance_limited(t_ns)
            return
        if self._probe_due_ns <= t_ns:
            self._probe_until(t_ns)
        if t_ns > self.t_ns:
            self.z = self._hold_matrix(t_ns - self.t_ns) @ self.z
            self.t_ns = t_ns

    def _switch_off(self) -> None:
        """The watchdog's event: advance to its instant (probes and tank limits included),
        then hold 0 V (through the supply's counters, if there is a supply)."""
        off_ns = self.power.disarm()  # disarmed until the next accepted frame
        self._advance_to(off_ns)
        self.power.switched_off(off_ns)
        self.z[3] = 0.0

    def _probe_until(self, t_ns: int) -> None:
        """Report every probe instant up to ``t_ns`` in one batch, advancing the state to the last.

        Between two frames the voltage is constant, so the states at ``k`` probe instants
        are ``M(j p) z`` for ``j = 0..k-1`` (``M`` the hold map): one stacked product instead
        of ``k`` steps (this is what keeps a 1 ms probe cheap behind a 10 ms ECU).
        """
        period = self.probe_period_ns
        due = self._probe_due_ns
        n = (t_ns - due) // period + 1
        if due > self.t_ns:
            self.z = self._hold_matrix(due - self.t_ns) @ self.z
        # Only z[3] (the voltage) is ever written in place, so these views stay true.
        if n == 1:
            rows = self.z[np.newaxis, :3]
        else:
            zs = self._probe_stack(n) @ self.z
            self.z = zs[-1]
            rows = zs[:, :3]
        self.t_ns = due + (n - 1) * period
        self._probe_due_ns = due + n * period
        self._probe(due * 1e-9, rows)  # type: ignore[misc]

    # -- the tank's limits (off unless tank.height_m or tank.floor) -------------------------

    def _advance_limited(self, t_ns: int) -> None:
        """``_advance_to`` with the limits: probe instant by probe instant (a clamp breaks the
        stacked product's linearity), the probe still called once per call, in one batch."""
        rows = []
        first = self._probe_due_ns
        period = self.probe_period_ns
        while self._probe_due_ns <= t_ns:
            self._hold_limited(self._probe_due_ns)
            rows.append(self.z[:3].copy())
            self._probe_due_ns += period
        if rows:
            self._probe(first * 1e-9, np.array(rows))  # type: ignore[misc]
        self._hold_limited(t_ns)

    def _hold_limited(self, t_ns: int) -> None:
        """Hold the voltage to ``t_ns`` with the limits, one event (a limit reached or left)
        at a time (``plant_sim.model.hold_with_limits``), counting the spill and the time
        full or empty."""
        top = self.tank_height_m
        while self.t_ns < t_ns:
            piece = hold_with_limits(
                self.model, self.z, t_ns - self.t_ns, self._mode, top, self.level_floor
            )
            c = self.counters
            if piece.during == FULL:
                c.spilled_m3 += piece.spilled_m3
                self._overflow_ns += piece.d_ns
                c.overflow_s = self._overflow_ns * 1e-9
            elif piece.during == EMPTY:
                self._empty_ns += piece.d_ns
                c.empty_s = self._empty_ns * 1e-9
            self.z, self.t_ns, self._mode = piece.z, self.t_ns + piece.d_ns, piece.after

    def _probe_stack(self, n: int) -> NDArray[np.float64]:
        """The hold maps over ``j`` probe periods, ``j = 0..n-1``, stacked ``(n, 4, 4)``."""
        if self._stack is None or len(self._stack) < n:
            size = max(n, 16)
            m = self.model.hold_matrix_ns(self.probe_period_ns)
            stack = np.empty((size, 4, 4))
            stack[0] = np.eye(4)
            for j in range(1, size):
                stack[j] = m @ stack[j - 1]
            self._stack = stack
        return self._stack[:n]

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        """Apply each voltage frame at its own timestamp, then sample what is due at ``now``."""
        self._receive(inbox)
        now_ns = round(now * 1e9)
        self._advance_to(now_ns)
        self.power.account(self.t_ns)
        return self._sample(now, now_ns)

    def _receive(self, inbox: list[can.Message]) -> None:
        """Each accepted voltage frame, applied through the power stage at its timestamp."""
        voltage_id, extended = self._voltage_id, self._voltage_extended
        for msg in inbox:
            if msg.arbitration_id != voltage_id or msg.is_extended_id != extended:
                self.counters.ignored_frames += 1
                continue
            status = self._voltage_rx.check(msg.data)
            if status not in ACCEPTED:
                self.counters.reject(status.value)
                continue
            t_ns = round(msg.timestamp * 1e9)
            if t_ns > self.t_ns:  # (at the paper preset it arrives at the plant's own time)
                self._advance_to(t_ns)
            commanded = self._voltage_rx.codec.decode(msg.data)["Voltage"]
            self.z[3] = self.power.command(commanded, self.t_ns)
            self.counters.voltage_frames += 1

    def _sample(self, now: float, now_ns: int) -> list[can.Message]:
        """The frames of the sensors due at ``now`` (the state is there)."""
        due = self._due
        out = []
        z = None
        for k, (codec, signal, row, period) in enumerate(self._sensors):
            if due[k] > now_ns:
                continue
            if z is None:
                z = self.z.tolist()
            # A sensor saturates at the end of its range, as a real one does; it is counted.
            value = z[row]
            clipped = False
            if k == 0 and self._read_level is not None:
                value, clipped = self._read_level(value)
            frozen = self._frozen[k]
            if frozen is not None:  # a stuck sensor (off unless a bench froze it)
                if frozen is _CAPTURE:
                    self._frozen[k] = value
                else:
                    value = frozen
                    self.frozen_samples[codec.message.name] += 1
            low, high = codec.limits[signal]
            if not low <= value <= high:
                value = min(max(value, low), high)
                clipped = True
            if clipped:
                self.counters.sensor_clipped += 1
            out.append(codec.frame(codec.encode({signal: value}), now))
            # The next instant of the schedule after now (skipping any a late call missed).
            due[k] += period
            if due[k] <= now_ns:
                missed = (now_ns - due[k]) // period + 1
                due[k] += missed * period
                self.counters.overruns += missed
        return out
