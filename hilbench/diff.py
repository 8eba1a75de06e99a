"""Comparing two runs' logs signal by signal: what a change to the ECU did, readably.

``diff_logs(a, b, db)`` pairs the decoded frames of each message in order (the n-th
MotorVoltage of A with the n-th of B) and reports, per signal, the first pair whose values
differ by more than the tolerance (default 0: exact), and the largest deviation and when;
per message, the frame counts of A and B and the largest difference in time between
paired frames; the frames of each log that did not decode; and a one-line verdict.
``DiffReport.text()`` is the report ``hilbench diff`` prints and a golden test's assertion
message.

Times in the report are A's (the first log's, "the reference"). Values are the DBC's
physical values, choices as numbers; two NaNs are equal (a float32 signal that carried a
NaN in both runs did not change). The E2E ``Crc`` of a protected message is not compared:
it is a function of the other bytes, so it differs exactly when they do (and would make
any ``tolerance`` useless); a frame whose CRC is wrong does not decode and is reported as
such. The alive ``Counter`` is compared like any signal.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from cantools.database.can import Database, Message
from numpy.typing import NDArray

import pump_dbc

from .dbc import message_named
from .errors import ConfigError
from .logs import DecodedLog, MessageTrack, read_log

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
        lines = [
            (
                f"hilbench diff: A {self.a}  B {self.b}  (times are A's; tolerance "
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


def _time_differences(ta: NDArray[np.float64], tb: NDArray[np.float64]) -> NDArray[np.float64]:
    """``|tA - tB|`` per pair, to the ns (no float noise); two equal stamps (NaN and NaN,
    inf and inf too) differ by 0, a non-finite one and any other by inf."""
    with np.errstate(invalid="ignore", over="ignore"):
        dt = np.round(np.abs(ta - tb) * 1e9) * 1e-9
    same = (ta == tb) | (np.isnan(ta) & np.isnan(tb))
    dt[same] = 0.0
    dt[~same & ~(np.isfinite(ta) & np.isfinite(tb))] = math.inf
    return dt


def _decode(message: Message, data: bytearray) -> dict[str, Any]:
    return dict(cast("dict[str, Any]", message.decode(bytes(data), decode_choices=False)))


def _message_diff(
    message: Message,
    fa: MessageTrack,
    fb: MessageTrack,
    tolerance: float,
    time_tolerance_s: float,
    signals: Sequence[str],
) -> MessageDiff:
    m = MessageDiff(message.name, len(fa), len(fb))
    by_signal = {s: SignalDiff(message.name, s) for s in signals}
    m.signals = list(by_signal.values())
    n = min(len(fa), len(fb))
    if n == 0:
        return m
    ta, tb = fa.times()[:n], fb.times()[:n]
    dt = _time_differences(ta, tb)
    worst = int(np.argmax(dt))
    if dt[worst] > 0:
        m.max_timing_s, m.max_timing_at_s = float(dt[worst]), float(ta[worst])
    late = np.flatnonzero(dt > time_tolerance_s + 1e-12)
    m.timing_diverging = int(late.size)
    if late.size:
        m.first_timing_s = float(ta[late[0]])
    # Equal payloads carry equal values: only the pairs whose bytes differ are decoded
    # (all of a multiplexed message's, whose signals come and go with the multiplexer).
    multiplexed = message.is_multiplexed()
    if multiplexed:
        rows = np.arange(n)
    else:
        rows = np.flatnonzero(np.any(fa.payloads()[:n] != fb.payloads()[:n], axis=1))
        for d in m.signals:
            d.pairs = n
    length = fa.length
    for i in rows.tolist():
        va = _decode(message, fa.data[i * length : (i + 1) * length])
        vb = _decode(message, fb.data[i * length : (i + 1) * length])
        t = float(ta[i])
        for sig, d in by_signal.items():
            if sig not in va or sig not in vb:
                continue
            if multiplexed:
                d.pairs += 1
            dev = _deviation(va[sig], vb[sig])
            if dev > d.max_deviation:
                d.max_deviation, d.max_at_s = dev, t
            if dev > tolerance:
                d.diverging += 1
                if d.first_s is None:
                    d.first_s, d.first_a, d.first_b = t, float(va[sig]), float(vb[sig])
    return m


def _compared(db: Database, name: str) -> list[str]:
    """The signals of ``name`` compared: all but the E2E CRC of a protected message."""
    signals = [s.name for s in db.get_message_by_name(name).signals]
    if pump_dbc.FrameCodec(db, name).protected:
        signals.remove("Crc")
    return signals


def diff_decoded(
    a: DecodedLog,
    b: DecodedLog,
    db: Database,
    *,
    tolerance: float = 0.0,
    time_tolerance_s: float = 0.0,
    names: Sequence[str] | None = None,
) -> DiffReport:
    """Compare two logs read with ``db``. ``names``: only these messages (default: every
    message of the DBC that either log holds, in DBC order)."""
    if not (math.isfinite(tolerance) and tolerance >= 0):
        raise ConfigError(f"--tolerance must be a number >= 0, got {tolerance!r}")
    if not (math.isfinite(time_tolerance_s) and time_tolerance_s >= 0):
        raise ConfigError(
            f"--time-tolerance must be a number of seconds >= 0, got {time_tolerance_s!r}"
        )
    known = [m.name for m in db.messages]
    if names:
        for name in names:
            message_named(db, name, "--name")
        wanted = list(dict.fromkeys(names))
    else:
        present = {i.name for log in (a, b) for i in log.ids.values()}
        wanted = [n for n in known if n in present]
    ta, tb = a.tracks_of(wanted), b.tracks_of(wanted)
    messages = [
        _message_diff(
            db.get_message_by_name(n), x, y, tolerance, time_tolerance_s, _compared(db, n)
        )
        for n, x, y in zip(wanted, ta, tb, strict=True)
    ]
    keep = set(wanted) if names else None

    def undecodable(log: DecodedLog) -> Counter[tuple[str, str | None, str]]:
        return Counter({k: v for k, v in log.undecodable.items() if keep is None or k[1] in keep})

    return DiffReport(
        a.path,
        b.path,
        tolerance,
        time_tolerance_s,
        messages,
        undecodable(a),
        undecodable(b),
        a.problems(),
        b.problems(),
    )


def diff_logs(a: str | Path, b: str | Path, db: Database, **options: Any) -> DiffReport:
    """``diff_decoded`` of two log files (any format ``hilbench.logs.read_log`` reads),
    each read once, keeping only the time stamps and payloads of the messages compared."""
    names = options.get("names") or [m.name for m in db.messages]
    for name in names:
        message_named(db, name, "--name")  # before reading two large logs
    return diff_decoded(
        read_log(a, db, messages=names), read_log(b, db, messages=names), db, **options
    )
