"""What the traffic itself says: counts, lost frames, ECU period jitter, latency.

Everything here is computed from frame timestamps and payloads as a recorder (or
``candump -L``) saw them, so it applies to any run, virtual or real time, and to logs from
other tools. ``TrafficStats`` takes one frame at a time in fixed memory (durations go into
``nodekit.Histogram``), so a recorder can feed it through a run of any length.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from cantools.database.can import Database

from nodekit import Histogram

__all__ = ["TrafficStats", "losses", "traffic_stats"]

#: Intervals and latencies are resolved to 1 us up to 200 ms; longer ones count as the max.
_RANGE_US = 200_000


class TrafficStats:
    """Counts per message, alive-counter gaps, ECU period jitter, sensor-to-actuator latency,
    and how many commands were computed from a sample of an earlier cycle.

    Jitter is the deviation of each MotorVoltage interval from the ECU period; latency is,
    for each MotorVoltage frame, the time since the TankLevel frame before it: the ECU's
    phase (when in its period its task runs, after the sample) plus how late things ran.
    A command from the sample of its own cycle comes about a phase after it, one from the
    sample before about a phase and a period after; one more than half a period beyond the
    phase is counted in ``stale_commands``. Period and phase are the ECU's, if known;
    otherwise (nodes someone else started) the median voltage interval stands for the
    period and the median latency for the phase.
    """

    def __init__(
        self, db: Database, *, ecu_period_s: float | None = None, ecu_phase_s: float | None = None
    ) -> None:
        self._by_id = {m.frame_id: m for m in db.messages}
        self._e2e = {
            m.frame_id for m in db.messages if {"Crc", "Counter"} <= {s.name for s in m.signals}
        }
        self._voltage_id = db.get_message_by_name("MotorVoltage").frame_id
        self._level_id = db.get_message_by_name("TankLevel").frame_id
        self.ecu_period_s = ecu_period_s
        self.ecu_phase_s = ecu_phase_s
        self.counts_by_id: dict[int, int] = {}
        self.lost: dict[str, int] = {}
        self.repeated: dict[str, int] = {}
        self._last_counter: dict[str, int] = {}
        self._last_voltage_t: float | None = None
        self._last_level_t: float | None = None
        self.intervals = Histogram(_RANGE_US)  #: between MotorVoltage frames
        self.latency = Histogram(_RANGE_US)  #: TankLevel to the next MotorVoltage

    def add(self, t: float, frame_id: int, data: bytes | bytearray) -> None:
        """One frame: its timestamp (s), arbitration id and payload, in the order seen."""
        self.counts_by_id[frame_id] = self.counts_by_id.get(frame_id, 0) + 1
        if frame_id in self._e2e and len(data) >= 2:
            name = self._by_id[frame_id].name
            c = data[1] & 0x0F
            last = self._last_counter.get(name)
            if last is not None:
                delta = (c - last) & 0x0F
                if delta == 0:
                    self.repeated[name] = self.repeated.get(name, 0) + 1
                elif delta > 1:
                    self.lost[name] = self.lost.get(name, 0) + delta - 1
            self._last_counter[name] = c
        if frame_id == self._level_id:
            self._last_level_t = t
        elif frame_id == self._voltage_id:
            if self._last_voltage_t is not None:
                self.intervals.add_s(t - self._last_voltage_t)
            self._last_voltage_t = t
            if self._last_level_t is not None:
                self.latency.add_s(t - self._last_level_t)

    def _name(self, frame_id: int) -> str:
        m = self._by_id.get(frame_id)
        return m.name if m is not None else f"0x{frame_id:X}"

    def result(self) -> dict[str, Any]:
        """The figures, JSON-ready (times in us; ``None`` where nothing was measured)."""
        period = self.ecu_period_s
        if period is None and self.intervals.n:
            period = self.intervals.percentile_us(50) * 1e-6
        jitter: dict[str, Any] = {"p50": None, "p99": None, "max": None, "n": 0}
        stale = None
        phase = self.ecu_phase_s
        if phase is None and self.latency.n:
            phase = self.latency.percentile_us(50) * 1e-6
        if period:
            jitter = self.intervals.folded(round(period * 1e6)).summary()
            stale = self.latency.count_above_us(((phase or 0.0) + period / 2) * 1e6)
        return {
            "frames": {self._name(i): n for i, n in self.counts_by_id.items()},
            "frames_lost": dict(self.lost),
            "frames_repeated": dict(self.repeated),
            "ecu_period_s": period,
            "ecu_period_jitter_us": jitter,
            "sensor_to_actuator_latency_us": self.latency.summary(),
            "stale_commands": stale,
        }


def traffic_stats(
    frames: Iterable[tuple[float, int, bytes]],
    db: Database,
    *,
    ecu_period_s: float | None = None,
    ecu_phase_s: float | None = None,
) -> dict[str, Any]:
    """``TrafficStats`` over ``frames`` (timestamp s, arbitration id, payload), in order."""
    stats = TrafficStats(db, ecu_period_s=ecu_period_s, ecu_phase_s=ecu_phase_s)
    for t, frame_id, data in frames:
        stats.add(t, frame_id, data)
    return stats.result()


def losses(timing: dict[str, Any]) -> dict[str, Any]:
    """What a real-time run lost, from its timing: the alive-counter gaps per message in
    what the recorder logged (``frames_lost``: any interface), and the frames the kernel
    dropped in front of each reader that tells (``kernel_drops``: socketcan), with
    ``any``: whether there was a loss at all. JSON-ready."""
    gaps = {k: v for k, v in (timing.get("frames_lost") or {}).items() if v}
    drops = dict(timing.get("kernel_drops") or {})
    return {
        "any": bool(gaps) or any(drops.values()),
        "counter_gaps": gaps,
        "kernel_drops": drops,
    }
