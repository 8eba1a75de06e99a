"""The plant's CAN node: takes voltage frames, sends level and speed frames.

A node is a step function with no clock and no bus of its own: the runtime calls
``step(now, inbox)`` at (or after) ``next_deadline()`` with the frames received since the
last call, and sends what it returns. Times are seconds on the runtime's time base; the
sample schedules are kept in integer nanoseconds so that instants that coincide in theory
(a 1 ms sensor and a 10 ms ECU at t = 0.3 s) coincide exactly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import can
import numpy as np
from numpy.typing import NDArray

import pump_dbc
from cantools.database.can import Database

from .model import PumpTankModel, PumpTankParams

__all__ = ["PlantNode", "PlantCounters", "Probe"]

#: Called with the first of ``k`` consecutive probe instants (s), the true states at them
#: (shape ``(k, 3)``, a row ``[i, omega, h]`` per instant, one probe period apart) and the
#: voltage held over them (V). Batches follow each other without gaps from t = 0, so the
#: n-th row overall is at ``n * probe_period_s``. The harness records the true level so.
Probe = Callable[[float, NDArray[np.float64], float], None]


@dataclass
class PlantCounters:
    """What the plant saw on the bus; faults are counted, never raised."""

    voltage_frames: int = 0
    rejected: dict[str, int] = field(default_factory=dict)  # E2E status -> count
    ignored_frames: int = 0  # frames of ids the plant does not receive
    sensor_clipped: int = 0  # samples outside the DBC range of their signal

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1


_NEVER = 2**62  # ns: a schedule that is off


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
        level_period_s: float | None = None,
        speed_period_s: float | None = None,
        probe_period_s: float | None = None,
        probe: Probe | None = None,
    ) -> None:
        """Sensor periods default to the DBC cycle times of ``TankLevel`` and ``PumpSpeed``.

        ``probe`` is called every ``probe_period_s`` (default: the level period) with the
        true state; it only observes, so it does not change what goes on the bus.
        """
        self.model = PumpTankModel(params)
        self._level = pump_dbc.FrameCodec(db, "TankLevel")
        self._speed = pump_dbc.FrameCodec(db, "PumpSpeed")
        voltage = pump_dbc.FrameCodec(db, "MotorVoltage")
        self._voltage_id = voltage.frame_id
        self._voltage_rx = pump_dbc.E2EReceiver(voltage)
        level_s = level_period_s or pump_dbc.cycle_time_s(self._level.message)
        speed_s = speed_period_s or pump_dbc.cycle_time_s(self._speed.message)
        if level_s is None or speed_s is None:
            raise ValueError("the DBC gives no cycle time for TankLevel/PumpSpeed: set the periods")
        self.level_period_ns = _ns(level_s, "level sensor period")
        self.speed_period_ns = _ns(speed_s, "speed sensor period")
        self.probe_period_ns = _ns(probe_period_s or level_s, "probe period")
        self._probe = probe
        # Next due instants (ns) of the level sensor and the tachometer; both start at t = 0.
        self._due = [0, 0]
        # The probe needs no steps of its own: _advance_to stops at each probe instant.
        self._probe_due_ns = 0 if probe is not None else _NEVER
        self._stack: tuple[NDArray[np.float64], NDArray[np.float64]] | None = None
        self.x: NDArray[np.float64] = np.zeros(3)
        self.t = 0.0  # the time the state refers to, s
        self.u_v = 0.0  # the voltage being held, V
        self.counters = PlantCounters()

    def next_deadline(self) -> float:
        return min(self._due) * 1e-9

    def _advance_to(self, t: float) -> None:
        """Hold the voltage from ``self.t`` to ``t``, reporting each probe instant on the way."""
        if self._probe_due_ns <= round(t * 1e9):
            self._probe_until(t)
        if t > self.t:
            self.x = self.model.advance(self.x, self.u_v, t - self.t)
            self.t = t

    def _probe_until(self, t: float) -> None:
        """Report every probe instant up to ``t`` in one batch, advancing the state to the last.

        Between two frames the voltage is constant, so the states at ``k`` probe instants
        are ``Phi(j p) x + Gamma(j p) u`` for ``j = 0..k-1``: one stacked product instead of
        ``k`` steps (this is what keeps a 1 ms probe cheap behind a 10 ms ECU).
        """
        period = self.probe_period_ns
        due = self._probe_due_ns
        n = (round(t * 1e9) - due) // period + 1
        first = due * 1e-9
        if first > self.t:
            self.x = self.model.advance(self.x, self.u_v, first - self.t)
        if n == 1:
            states = self.x[np.newaxis, :]
        else:
            phis, gammas = self._probe_stack(n)
            states = phis @ self.x + gammas * self.u_v
            self.x = states[-1]
        self.t = (due + (n - 1) * period) * 1e-9
        self._probe_due_ns = due + n * period
        self._probe(first, states, self.u_v)  # type: ignore[misc]

    def _probe_stack(self, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``Phi(j p)`` and ``Gamma(j p)`` for ``j = 0..n-1``, ``p`` the probe period."""
        if self._stack is None or len(self._stack[0]) < n:
            size = max(n, 16)
            phi, gamma = self.model.step_matrices(self.probe_period_ns * 1e-9)
            phis = np.empty((size, 3, 3))
            gammas = np.empty((size, 3))
            phis[0], gammas[0] = np.eye(3), 0.0
            for j in range(1, size):
                phis[j] = phi @ phis[j - 1]
                gammas[j] = phi @ gammas[j - 1] + gamma
            self._stack = (phis, gammas)
        return self._stack[0][:n], self._stack[1][:n]

    def step(self, now: float, inbox: list[can.Message]) -> list[can.Message]:
        """Apply each voltage frame at its own timestamp, then sample what is due at ``now``."""
        for msg in inbox:
            if msg.arbitration_id != self._voltage_id or msg.is_extended_id:
                self.counters.ignored_frames += 1
                continue
            status = self._voltage_rx.check(msg.data)
            if not status.accepted:
                self.counters.reject(status.value)
                continue
            self._advance_to(msg.timestamp)
            self.u_v = self._voltage_rx.codec.decode(msg.data)["Voltage"]
            self.counters.voltage_frames += 1
        self._advance_to(now)
        now_ns = round(now * 1e9)
        due = self._due
        out = []
        if due[0] <= now_ns:
            out.append(self._sample(now, self._level, "Level", float(self.x[2])))
            due[0] = _next_due(due[0], self.level_period_ns, now_ns)
        if due[1] <= now_ns:
            out.append(self._sample(now, self._speed, "Speed", float(self.x[1])))
            due[1] = _next_due(due[1], self.speed_period_ns, now_ns)
        return out

    def _sample(
        self, now: float, codec: pump_dbc.FrameCodec, signal: str, value: float
    ) -> can.Message:
        # A sensor saturates at the end of its range, as a real one does; it is counted.
        value, clipped = codec.clip(signal, value)
        self.counters.sensor_clipped += clipped
        return can.Message(
            timestamp=now,
            arbitration_id=codec.frame_id,
            is_extended_id=False,
            data=codec.encode({signal: value}),
        )


def _next_due(due_ns: int, period_ns: int, now_ns: int) -> int:
    """The first instant of the schedule after ``now_ns`` (skips samples a late call missed)."""
    due_ns += period_ns
    if due_ns <= now_ns:
        due_ns += ((now_ns - due_ns) // period_ns + 1) * period_ns
    return due_ns
