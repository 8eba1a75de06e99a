"""Bounds on a run's work, checked before it starts: how many frames, how much log.

A run's length is the user's (``run.step_at_s + run.duration_s`` of simulated time), and
its work grows with it: every frame is encoded, sent, decoded and written to the log. A
typo (``--duration 1e308``, a sweep's ``duration_s = 1e12``) would otherwise run until the
disk is full. ``run_size`` estimates the frames from the nodes' own schedules (the periods
the built nodes run at, so nothing here restates their rules), and ``check_run`` refuses,
in one line that gives the estimate and the setting that raises the limit, a run over
``run.max_frames``, and a run too short to measure: a step response needs two level frames
after the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import ConfigError

__all__ = [
    "LOG_BYTES_PER_FRAME",
    "RunSize",
    "bytes_text",
    "check_replay",
    "check_run",
    "describe_size",
    "frames_text",
    "run_size",
]

#: The bytes of one candump ``-L`` line of an 8-byte frame, as the recorder writes it:
#: ``(3600.000000) vcan0 110#A000000000000000 R`` and its newline is 45 (41 before 10 s).
LOG_BYTES_PER_FRAME = 45


@dataclass(frozen=True)
class RunSize:
    """What a run will make, estimated from its nodes' schedules (floats: may be inf)."""

    simulated_s: float  #: the step's time plus the duration after it
    frames: float  #: frames on the bus over the whole run
    probe_samples: float  #: true-level samples the plant's probe keeps

    @property
    def log_bytes(self) -> float:
        return self.frames * LOG_BYTES_PER_FRAME


def _per_s(period_ns: int) -> float:
    return 1e9 / period_ns


def run_size(nodes: Any) -> RunSize:
    """The size of a run of ``nodes`` (``hilbench.scenario.BenchNodes``): every periodic
    frame of the tester, the plant's two sensors and the ECU (its voltage every period,
    its three status frames every status period) over ``step_at_s + duration_s``. The wait
    for the ECU to reach RUN before the step, lost and faulted frames are not counted."""
    s = nodes.scenario
    simulated_s = s.run.step_at_s + s.run.duration_s
    ecu, plant = nodes.ecu, nodes.plant
    per_s = (
        _per_s(nodes.tester.period_ns)
        + _per_s(plant.level_period_ns)
        + _per_s(plant.speed_period_ns)
        + _per_s(ecu.period_ns)
        + 3 * _per_s(ecu.status_period_ns)
    )
    return RunSize(simulated_s, simulated_s * per_s, simulated_s * _per_s(plant.probe_period_ns))


def _count(x: float) -> str:
    return f"{x:,.0f}" if x < 1e7 else f"{x:.3g}"


def bytes_text(x: float) -> str:
    """A size in bytes as people read it: ``27.5 TB``, ``82.3 kB``."""
    if not math.isfinite(x):
        return "more than 1e308 bytes"
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if x >= size:
            return f"{x / size:.3g} {unit}"
    return f"{x:.0f} bytes"


def frames_text(frames: float) -> str:
    """``about N frames``, or that a float cannot count them."""
    if not math.isfinite(frames):
        return "more frames than a float counts (more than 1e308)"
    return f"about {_count(frames)} frames"


def describe_size(frames: float) -> str:
    """``about N frames (a log of about B)``: how a refusal says a run's size."""
    if not math.isfinite(frames):
        return frames_text(frames)
    return f"{frames_text(frames)} (a log of about {bytes_text(frames * LOG_BYTES_PER_FRAME)})"


def check_run(nodes: Any) -> RunSize:
    """Refuse (``ConfigError``, one line) a run of ``nodes`` over ``run.max_frames``, one
    whose duration holds fewer than two level frames after the step, or one that times
    CAN FD frames on the classic wire model; its size otherwise."""
    s = nodes.scenario
    size = run_size(nodes)
    limit = s.run.max_frames
    raise_it = "set run.max_frames higher to run it"
    if not size.frames <= limit:
        field = "run.step_at_s" if s.run.step_at_s > s.run.duration_s else "run.duration_s"
        raise ConfigError(
            f"{field}: a run of {size.simulated_s:g} s (the step at "
            f"{s.run.step_at_s:g} s, then {s.run.duration_s:g} s) would send "
            f"{describe_size(size.frames)}, more than run.max_frames = {limit:,} "
            f"({raise_it})"
        )
    fd = sorted(m.name for m in nodes.db.messages if m.is_fd)
    if fd and s.wire is not None and s.wire.bitrate is not None:
        raise ConfigError(
            f"wire.bitrate: the wire model times classic CAN frames, and the DBC's "
            f"{', '.join(fd)} {'is' if len(fd) == 1 else 'are'} CAN FD (leave the bitrate "
            "out: frames then take no time)"
        )
    for period_ns, what, period in (
        (nodes.plant.probe_period_ns, "samples of the true level", "run.probe_period_s is"),
        (nodes.plant.level_period_ns, "level frames", "the level sensor's period is"),
    ):
        period_s = period_ns * 1e-9
        if s.run.duration_s < 2 * period_s:
            raise ConfigError(
                f"run.duration_s: {s.run.duration_s:g} s after the step holds fewer than two "
                f"{what} ({period} {period_s:g} s), and a step response needs two: make it "
                f"at least {2 * period_s:g} s"
            )
    return size


def check_replay(ecu: Any, inputs: int, end_s: float, max_frames: int, source: str) -> float:
    """Refuse (``ConfigError``) a replay whose log's last time stamp (``end_s``) would have
    the ECU send, with the ``inputs`` replayed, more than ``max_frames``: a log whose last
    line says t = 1e9 s would otherwise replay for ever. The frames, if not."""
    per_s = _per_s(ecu.period_ns) + 3 * _per_s(ecu.status_period_ns)
    frames = inputs + end_s * per_s
    if not frames <= max_frames:
        raise ConfigError(
            f"{source}: replayed to its last time stamp, {end_s:g} s, the ECU would send "
            f"{describe_size(frames)}, more than run.max_frames = {max_frames:,} (set "
            "run.max_frames higher to run it)"
        )
    return frames
