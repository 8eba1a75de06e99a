"""What the traffic itself says, from a recorded log: counts, lost frames, timing.

Everything here is computed from frame timestamps and payloads as a recorder (or
``candump -L``) saw them, so it applies to any run, virtual or real time, and to logs from
other tools.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np
from cantools.database.can import Database

__all__ = ["traffic_stats", "summary_us"]


def summary_us(values_s: Iterable[float]) -> dict[str, float | None]:
    """p50, p99 and max of a series of durations in seconds, in microseconds."""
    v = np.asarray(list(values_s), dtype=float)
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {
        "p50": float(np.percentile(v, 50) * 1e6),
        "p99": float(np.percentile(v, 99) * 1e6),
        "max": float(v.max() * 1e6),
        "n": int(v.size),
    }


def traffic_stats(
    frames: Iterable[tuple[float, int, bytes]],
    db: Database,
    *,
    ecu_period_s: float | None = None,
) -> dict[str, Any]:
    """Counts per message, alive-counter gaps, ECU period jitter, sensor-to-actuator latency,
    and how many commands were computed from a sample of an earlier cycle (``stale_commands``).

    ``frames``: (timestamp s, arbitration id, payload) in the order seen. Jitter is the
    deviation of each MotorVoltage interval from ``ecu_period_s``; latency is, for each
    MotorVoltage frame, the time since the TankLevel frame before it.
    """
    by_id = {m.frame_id: m for m in db.messages}
    counts: dict[str, int] = {}
    last_counter: dict[str, int] = {}
    lost: dict[str, int] = {}
    repeated: dict[str, int] = {}
    voltage_t: list[float] = []
    latency: list[float] = []
    last_level_t: float | None = None
    voltage_id = db.get_message_by_name("MotorVoltage").frame_id
    level_id = db.get_message_by_name("TankLevel").frame_id
    for t, frame_id, data in frames:
        m = by_id.get(frame_id)
        name = m.name if m is not None else f"0x{frame_id:X}"
        counts[name] = counts.get(name, 0) + 1
        if m is not None and len(data) >= 2 and {"Crc", "Counter"} <= {s.name for s in m.signals}:
            c = data[1] & 0x0F
            if name in last_counter:
                delta = (c - last_counter[name]) & 0x0F
                if delta == 0:
                    repeated[name] = repeated.get(name, 0) + 1
                elif delta > 1:
                    lost[name] = lost.get(name, 0) + delta - 1
            last_counter[name] = c
        if frame_id == level_id:
            last_level_t = t
        elif frame_id == voltage_id:
            voltage_t.append(t)
            if last_level_t is not None:
                latency.append(t - last_level_t)
    jitter: dict[str, float | None] = {"p50": None, "p99": None, "max": None, "n": 0}
    stale = None
    if ecu_period_s:
        if len(voltage_t) > 1:
            jitter = summary_us(np.abs(np.diff(voltage_t) - ecu_period_s))
        # A command sent more than half a period after the last level frame was computed
        # from a sample of an earlier cycle: the control task ran before its sample came.
        stale = int(np.sum(np.asarray(latency) > ecu_period_s / 2))
    return {
        "frames": counts,
        "frames_lost": lost,
        "frames_repeated": repeated,
        "ecu_period_jitter_us": jitter,
        "sensor_to_actuator_latency_us": summary_us(latency),
        "stale_commands": stale,
    }
