"""Comparing two runs' logs signal by signal: what a change to the ECU did, readably.

``diff_logs(a, b, db)`` pairs the decoded frames of each message in order (the n-th
MotorVoltage of A with the n-th of B) and reports, per signal, the first pair whose values
differ by more than the tolerance (default 0: exact), and the largest deviation and when;
per message, the frame counts of A and B and the largest difference in time between
paired frames; the frames of each log that did not decode; and a one-line verdict.
``DiffReport.text()`` is the report ``hilbench diff`` prints and a golden test's assertion
message.

Times in the report are A's (the first log's, "the reference"). With ``align_start`` each
log's times count from its own first frame, so that a run logged on the wall clock (a
``candump`` capture, ``--log-start``) compares with one in virtual time; from a wall-clock
start they are kept to the microsecond (a double holds no more of them at 1.7e9 s).

Values are the DBC's physical values, choices as numbers; two NaNs are equal (a float32
signal that carried a NaN in both runs did not change). The E2E ``Crc`` of a protected
message is not compared: it is a function of the other bytes, so it differs exactly when
they do (and would make any ``tolerance`` useless); a frame whose CRC is wrong does not
decode and is reported as such. The alive ``Counter`` is compared like any signal.

The two logs are streamed side by side (``hilbench.logs.scan_log``), a frame from each in
turn, each pair compared as soon as both of its frames are read; only pairs whose payloads
differ are decoded again. Nothing per frame is kept but each log's per-id time stamps and
the frames one log has read ahead of the other (none, for two runs of one scenario).
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

from cantools.database.can import Database, Message

import pump_dbc

from .dbc import message_named
from .errors import ConfigError
from .logs import DecodedLog, LogFrame, scan_log

__all__ = ["DiffReport", "MessageDiff", "SignalDiff", "diff_decoded", "diff_logs"]


@dataclass
class SignalDiff:
    """One signal of one message over the paired frames."""

    message: str
    signal: str
    pairs: int = 0  #: frame pairs that both carried the signal
    first_s: float | None = None  #: A's time of the first pair beyond the tolerance
    first_a: float | None = None  #: the values there
    first_b: float | None = None
    diverging: int = 0  #: pairs beyond the tolerance
    max_deviation: float = 0.0  #: the largest |A - B| (inf: one NaN, one number)
    max_at_s: float | None = None  #: A's time of it

    @property
    def same(self) -> bool:
        return self.first_s is None

    @property
    def qualified(self) -> str:
        return f"{self.message}.{self.signal}"


@dataclass
class MessageDiff:
    """One message: frame counts, timing, and its signals."""

    name: str
    frames_a: int
    frames_b: int
    max_timing_s: float = 0.0  #: the largest |tA - tB| over the paired frames
    max_timing_at_s: float | None = None  #: A's time of it
    timing_diverging: int = 0  #: pairs further apart in time than the time tolerance
    first_timing_s: float | None = None  #: A's time of the first of those
    signals: list[SignalDiff] = field(default_factory=list)

    @property
    def same(self) -> bool:
        return (
            self.frames_a == self.frames_b
            and not self.timing_diverging
            and all(s.same for s in self.signals)
        )


@dataclass
class DiffReport:
    """What ``diff_logs`` found."""

    a: Path
    b: Path
    tolerance: float
    time_tolerance_s: float
    messages: list[MessageDiff]
    #: per log, (id text, message name or None, problem) -> frames not decoded
    undecodable_a: Counter[tuple[str, str | None, str]]
    undecodable_b: Counter[tuple[str, str | None, str]]
    problems_a: list[str] = field(default_factory=list)  #: lines not read, and the like
    problems_b: list[str] = field(default_factory=list)
    #: With ``align_start``: each log's first frame's time, which its times count from.
    origins: tuple[float, float] | None = None

    @property
    def same(self) -> bool:
        """No message differs and the same frames failed to decode in both."""
        return all(m.same for m in self.messages) and self.undecodable_a == self.undecodable_b

    def diverging_signals(self) -> list[SignalDiff]:
        """The signals that differ, earliest first divergence first."""
        out = [s for m in self.messages for s in m.signals if not s.same]
        return sorted(out, key=_when)

    def verdict(self) -> str:
        """One line: same, or what differs and where it starts."""
        pairs = sum(min(m.frames_a, m.frames_b) for m in self.messages)
        if self.same:
            return (
                f"same: {len(self.messages)} message(s), {pairs} frame pair(s), "
                f"tolerance {self.tolerance:g}"
            )
        parts = []
        signals = self.diverging_signals()
        if signals:
            t0 = signals[0].first_s
            at = [s.qualified for s in signals if _when(s) == _when(signals[0])]
            more = f" and {len(at) - 6} more" if len(at) > 6 else ""
            parts.append(
                f"{len(signals)} signal(s) diverge, first at t = {t0:.6f} s: "
                f"{', '.join(at[:6])}{more}"
            )
        counts = [m.name for m in self.messages if m.frames_a != m.frames_b]
        if counts:
            parts.append(f"frame counts differ: {', '.join(counts)}")
        timing = [m.name for m in self.messages if m.timing_diverging]
        if timing:
            parts.append(f"frame timing differs: {', '.join(timing)}")
        if self.undecodable_a != self.undecodable_b:
            parts.append("the frames that do not decode differ")
        return "different: " + "; ".join(parts)

    def text(self) -> str:
        """The readable report: one block per message, then what did not decode, then the
        verdict."""
        times = "times are A's"
        if self.origins is not None:
            oa, ob = self.origins
            times += f" from its first frame at {oa:.6f} s, B's from its first at {ob:.6f} s"
        lines = [
            (
                f"hilbench diff: A {self.a}  B {self.b}  ({times}; tolerance "
                f"{self.tolerance:g}, timing {self.time_tolerance_s:g} s)"
            )
        ]
        for m in self.messages:
            timing = (
                "same times"
                if not m.max_timing_s
                else f"largest timing difference {m.max_timing_s * 1e6:.0f} us at t = "
                f"{m.max_timing_at_s:.6f} s"
            )
            if m.timing_diverging:
                timing += (
                    f" ({m.timing_diverging} pair(s) beyond {self.time_tolerance_s:g} s"
                    f", first at t = {m.first_timing_s:.6f} s)"
                )
            counts = f"frames {m.frames_a}/{m.frames_b}" + (
                ""
                if m.frames_a == m.frames_b
                else f" (DIFFERENT: {abs(m.frames_a - m.frames_b)} more in "
                f"{'A' if m.frames_a > m.frames_b else 'B'})"
            )
            same = [s.signal for s in m.signals if s.same]
            lines.append(
                f"  {m.name}: {counts}, {timing}"
                + (f"; signals the same: {', '.join(same)}" if same else "")
            )
            for s in m.signals:
                if s.same:
                    continue
                lines.append(
                    f"    {s.signal}: first divergence at t = {s.first_s:.6f} s "
                    f"(A {_num(s.first_a)}, B {_num(s.first_b)}); {s.diverging} of "
                    f"{s.pairs} frames differ; max deviation {_num(s.max_deviation)} "
                    f"at t = {s.max_at_s:.6f} s"
                )
        for label, undecodable, problems in (
            ("A", self.undecodable_a, self.problems_a),
            ("B", self.undecodable_b, self.problems_b),
        ):
            for (frame_id, name, problem), n in sorted(undecodable.items()):
                what = f"id {frame_id}" + (f" ({name})" if name else "")
                lines.append(f"  not decoded in {label}: {what}: {n} frame(s): {problem}")
            for p in problems:
                if "not decoded" not in p:  # (those are the lines above)
                    lines.append(f"  {label}: {p}")
        lines.append(f"  verdict: {self.verdict()}")
        return "\n".join(lines)


def _when(s: SignalDiff) -> tuple[bool, float]:
    """A signal's first divergence as a sort key: in time, a NaN time stamp last."""
    t = s.first_s
    return (True, 0.0) if t is None or math.isnan(t) else (False, t)


def _num(v: float | None) -> str:
    return "-" if v is None else f"{v:.9g}"


def _deviation(a: Any, b: Any) -> float:
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b):
        return 0.0 if math.isnan(a) and math.isnan(b) else math.inf
    if a == b:  # (infinities of one sign too)
        return 0.0
    return abs(a - b)


def _decode(message: Message, data: bytes) -> dict[str, Any]:
    return dict(cast("dict[str, Any]", message.decode(data, decode_choices=False)))


def _time_difference(ta: float, tb: float) -> float:
    """``|tA - tB|`` to the ns (no float noise); two equal stamps (NaN and NaN too) differ
    by 0, a NaN (a stamp that was not finite) and a number by inf."""
    if ta == tb or (ta != ta and tb != tb):
        return 0.0
    if not (math.isfinite(ta) and math.isfinite(tb)):
        return math.inf
    return round(abs(ta - tb) * 1e9) * 1e-9


class _Pairs:
    """One message's comparison, fed frame by frame from both logs: the n-th decoded frame
    of A is paired with the n-th of B as soon as both have been read; only the frames one
    log has read ahead of the other are held."""

    def __init__(
        self, message: Message, signals: Sequence[str], tolerance: float, time_tolerance_s: float
    ) -> None:
        self.message = message
        self.diff = MessageDiff(message.name, 0, 0)
        self.by_signal = {s: SignalDiff(message.name, s) for s in signals}
        self.diff.signals = list(self.by_signal.values())
        self.tolerance = tolerance
        self.late_s = time_tolerance_s + 1e-12
        self.multiplexed = message.is_multiplexed()
        self.held: tuple[deque[tuple[float, bytes]], deque[tuple[float, bytes]]] = (
            deque(),
            deque(),
        )
        self.pairs = 0

    def add(self, side: int, t: float, data: bytes) -> None:
        if side == 0:
            self.diff.frames_a += 1
        else:
            self.diff.frames_b += 1
        other = self.held[1 - side]
        if not other:
            self.held[side].append((t, data))
            return
        t2, data2 = other.popleft()
        if side == 0:
            self._pair(t, data, t2, data2)
        else:
            self._pair(t2, data2, t, data)

    def _pair(self, ta: float, da: bytes, tb: float, db: bytes) -> None:
        m = self.diff
        self.pairs += 1
        dt = _time_difference(ta, tb)
        if dt > m.max_timing_s:
            m.max_timing_s, m.max_timing_at_s = dt, ta
        if dt > self.late_s:
            m.timing_diverging += 1
            if m.first_timing_s is None:
                m.first_timing_s = ta
        # Equal payloads carry equal values: only pairs whose bytes differ are decoded
        # (all of a multiplexed message's, whose signals come and go with the multiplexer).
        if da == db and not self.multiplexed:
            return
        va, vb = _decode(self.message, da), _decode(self.message, db)
        for sig, d in self.by_signal.items():
            if sig not in va or sig not in vb:
                continue
            if self.multiplexed:
                d.pairs += 1
            dev = _deviation(va[sig], vb[sig])
            if dev > d.max_deviation:
                d.max_deviation, d.max_at_s = dev, ta
            if dev > self.tolerance:
                d.diverging += 1
                if d.first_s is None:
                    d.first_s, d.first_a, d.first_b = ta, float(va[sig]), float(vb[sig])

    def result(self) -> MessageDiff:
        if not self.multiplexed:
            for d in self.diff.signals:
                d.pairs = self.pairs
        return self.diff


def _compared(db: Database, name: str) -> list[str]:
    """The signals of ``name`` compared: all but the E2E CRC of a protected message."""
    signals = [s.name for s in db.get_message_by_name(name).signals]
    if pump_dbc.FrameCodec(db, name).protected:
        signals.remove("Crc")
    return signals


def diff_logs(
    a: str | Path,
    b: str | Path,
    db: Database,
    *,
    tolerance: float = 0.0,
    time_tolerance_s: float = 0.0,
    names: Sequence[str] | None = None,
    align_start: bool = False,
) -> DiffReport:
    """Compare two log files (any format ``hilbench.logs.read_log`` reads) decoded with
    ``db``. ``names``: only these messages (default: every message of the DBC that either
    log holds, in DBC order). ``align_start``: each log's times from its first frame (see
    the module's docstring). Both are streamed side by side, in bounded memory: what is
    held is each log's per-id time stamps and the frames one log has read ahead of the
    other."""
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ConfigError(f"--tolerance must be a number >= 0, got {tolerance!r}")
    if not (math.isfinite(time_tolerance_s) and time_tolerance_s >= 0):
        raise ConfigError(
            f"--time-tolerance must be a number of seconds >= 0, got {time_tolerance_s!r}"
        )
    for name in names or ():
        message_named(db, name, "--name")
    known = [m.name for m in db.messages]
    compared = list(dict.fromkeys(names)) if names else known
    pairs = {
        n: _Pairs(db.get_message_by_name(n), _compared(db, n), tolerance, time_tolerance_s)
        for n in compared
    }
    scans = (scan_log(a, db), scan_log(b, db))
    sides: list[Iterator[LogFrame] | None] = [iter(scans[0]), iter(scans[1])]
    origins: list[float | None] = [None, None] if align_start else [0.0, 0.0]
    digits = [9, 9]
    while sides[0] is not None or sides[1] is not None:
        for side, frames in enumerate(sides):
            if frames is None:
                continue
            f = next(frames, None)
            if f is None:
                sides[side] = None
                continue
            origin = origins[side]
            if origin is None and math.isfinite(f.t):
                origins[side] = origin = f.t
                digits[side] = 6 if abs(f.t) >= 1e6 else 9
            if f.values is not None and f.name in pairs:
                t = f.t if not align_start or origin is None else round(f.t - origin, digits[side])
                pairs[f.name].add(side, t, f.data)
    la, lb = scans[0].log, scans[1].log
    if names:
        wanted = compared
    else:
        present = {i.name for log in (la, lb) for i in log.ids.values()}
        wanted = [n for n in known if n in present]
    keep = set(wanted) if names else None

    def undecodable(log: DecodedLog) -> Counter[tuple[str, str | None, str]]:
        return Counter({k: v for k, v in log.undecodable.items() if keep is None or k[1] in keep})

    return DiffReport(
        la.path,
        lb.path,
        tolerance,
        time_tolerance_s,
        [pairs[n].result() for n in wanted],
        undecodable(la),
        undecodable(lb),
        la.problems(),
        lb.problems(),
        (origins[0] or 0.0, origins[1] or 0.0) if align_start else None,
    )


def diff_decoded(a: DecodedLog, b: DecodedLog, db: Database, **options: Any) -> DiffReport:
    """``diff_logs`` of the files of two logs already read (they are read again, side by
    side)."""
    return diff_logs(a.path, b.path, db, **options)
