"""Reading a CAN log back: any format python-can's ``LogReader`` reads, decoded with a DBC.

The one reader behind ``hilbench metrics``, ``dump``, ``replay`` and ``diff``. It reads what
the bench writes (candump ``-L`` text), ``candump -L`` captures from a real or virtual bus,
and the other formats python-can reads (``.asc``, ``.blf``, ``.trc``, ``.csv``, ...), and it
never hides a frame: every frame is handed on, decoded where the DBC can, with the reason
where it cannot (an id the DBC does not know, the wrong length, a bad E2E CRC), and the
reasons are counted per id.

It streams. ``scan_log`` yields the frames one at a time (a candump file is read line by
line, never whole) while it fills a ``DecodedLog``: counters per id and per reason, and,
compactly (``array``, never a Python object per frame), each id's time stamps and
positions and the series of the signals a command asked for (``signals``). ``read_log`` is
the scan run to its end. What was not kept can be read again from the file
(``DecodedLog.frames``, ``of``, ``series``).

A log that is damaged is read as far as it can be:

- candump text (``.log``) is line by line, lines ending at ``\\n`` only (a ``\\r``, a
  ``\\x1c`` or a U+2028 inside a line does not start another, so the line numbers are
  those of ``grep -n``): a line python-can cannot parse (garbage, a line cut off by an
  interrupted capture, one longer than ``MAX_LINE`` characters) is skipped and reported
  with its number;
- in the other formats a parse error ends the reading at that point (their readers keep
  state across lines, or are binary); what was read before it is kept and the stop is
  reported. Frames are named there by their number in the file (``frame 12``).

Time stamps are data and are checked as they are read: a stamp earlier than the frame's
before it (the log's time goes backwards), one that is not a number or infinite, a
negative one, and a gap in an id's frames longer than ``GAP_CYCLES`` of its cycle (the
DBC's ``GenMsgCycleTime`` or the id's median interval in the log, the longer) are problems,
reported with their line. A log whose time goes backwards, or has a stamp that is not a
finite number, has no time axis to measure on: ``DecodedLog.clock_fault`` says why, and
``hilbench metrics`` refuses its figures.

Only a log with nothing readable in it, or that cannot be opened, is an error
(``LogError``, one line naming the file). E2E (profile 2) is checked per protected message
as a receiver would (``pump_dbc.E2EReceiver``): counter gaps, repeats and CRC errors are
counted, and a frame that fails its CRC is not decoded. A command's SecOC MAC is not checked
(the reader has no key); its Freshness and Mac are decoded like any signal.
"""

from __future__ import annotations

import math
from array import array
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, TextIO, cast

import can
import numpy as np
from cantools.database.can import Database, Message
from numpy.typing import NDArray

import pump_dbc
from pump_dbc import E2EStatus

from .errors import LogError

__all__ = [
    "GAP_CYCLES",
    "MAX_LINE",
    "DecodedLog",
    "FrameDecoder",
    "IdTrack",
    "LogFrame",
    "LogScan",
    "read_log",
    "scan_log",
]

#: Most lines (or time stamps) of a damaged log reported one by one; the rest are counted.
_MAX_REPORTED_LINES = 10
#: A gap in an id's frames is a problem when it is longer than this many of its cycles.
GAP_CYCLES = 10
#: The longest candump line read (characters): a real one is under 200 (CAN FD, 64 bytes).
#: A longer one is skipped as not understood, without holding it in memory.
MAX_LINE = 4096


@dataclass(frozen=True)
class LogFrame:
    """One frame of a log, as read and (where the DBC can) decoded."""

    t: float  #: time stamp, s (the log's own time base; NaN if it was not finite)
    frame_id: int
    extended: bool
    data: bytes
    name: str | None  #: the DBC message, None if the DBC has no such id
    #: Signal -> raw value (numbers, not choice names); None if not decoded (see ``problem``)
    values: dict[str, Any] | None
    problem: str | None = None  #: why not decoded: "unknown id", "wrong length 3", "wrong crc"
    e2e: str | None = None  #: the E2E status of a protected message (``E2EStatus.value``)
    #: The message as python-can read it, unchanged (replay sends it as recorded)
    message: can.Message | None = field(default=None, repr=False, compare=False)
    #: where it is in the file: its line (candump text), else its number among the frames
    position: int = 0
    #: what is wrong with its time stamp: "backwards", "not finite", "negative", or None
    clock: str | None = None

    @property
    def id_text(self) -> str:
        """The id as candump prints it: 3 hex digits, or 8 for an extended id."""
        return f"{self.frame_id:08X}" if self.extended else f"{self.frame_id:03X}"


@dataclass
class IdTrack:
    """One id's frames, compactly: their time stamps (s, NaN where not finite) and
    positions in the file, in file order."""

    id_text: str
    name: str | None
    cycle_s: float | None  #: the DBC's GenMsgCycleTime, s (None: unknown id or none given)
    t: array[float] = field(default_factory=lambda: array("d"))
    positions: array[int] = field(default_factory=lambda: array("I"))  #: (4 bytes: 4e9 lines)


@dataclass(frozen=True)
class Gap:
    """The gaps of one id longer than ``GAP_CYCLES`` of its cycle."""

    id_text: str
    name: str | None
    cycle_s: float  #: the cycle it was measured against
    count: int
    longest_s: float
    position: int  #: of the frame after the longest


class _Sites:
    """How often something happened, and where (the first ``_MAX_REPORTED_LINES``)."""

    def __init__(self) -> None:
        self.count = 0
        self.first: list[tuple[int, float, float]] = []  # (position, t, previous t)

    def add(self, position: int, t: float, before: float = math.nan) -> None:
        self.count += 1
        if len(self.first) < _MAX_REPORTED_LINES:
            self.first.append((position, t, before))

    def where(self, unit: str) -> str:
        more = self.count - len(self.first)
        return ", ".join(f"{unit} {p}" for p, _, _ in self.first) + (
            f" and {more} more" if more > 0 else ""
        )


@dataclass
class DecodedLog:
    """A whole log, as read: what could not be read or decoded, what is wrong with its
    time stamps, and what a command asked to keep. Frames themselves are not kept:
    ``frames()`` reads them again."""

    path: Path
    db: Database = field(repr=False)
    #: (id text, message name or None, problem) -> frames not decoded for that reason
    undecodable: Counter[tuple[str, str | None, str]] = field(default_factory=Counter)
    #: message name -> E2E status value -> frames (protected messages only)
    e2e: dict[str, Counter[str]] = field(default_factory=dict)
    #: line numbers (text formats) python-can could not parse, at most ``_MAX_REPORTED_LINES``
    bad_lines: list[int] = field(default_factory=list)
    bad_line_count: int = 0  #: all of them
    first_bad_line: str = ""  #: the text of the first one (shortened)
    #: where and why reading stopped early (a format read as a whole), else None
    stopped: str | None = None
    skipped: Counter[str] = field(default_factory=Counter)  #: error/remote frames
    frame_count: int = 0  #: frames read (error and remote frames not counted)
    #: what a frame's position is: "line" (candump text) or "frame" (its number)
    unit: str = "line"
    ids: dict[tuple[bool, int], IdTrack] = field(default_factory=dict)  #: by (extended, id)
    #: (message, signal) -> (t, value) of the decoded frames, for the ``signals`` asked for
    kept: dict[tuple[str, str], tuple[array[float], array[float]]] = field(default_factory=dict)
    first_t: float | None = None  #: the first finite time stamp, s
    last_t: float | None = None  #: the last finite one (in file order)
    backwards: _Sites = field(default_factory=_Sites, repr=False)
    not_finite: _Sites = field(default_factory=_Sites, repr=False)
    negative: _Sites = field(default_factory=_Sites, repr=False)
    gaps: list[Gap] = field(default_factory=list)

    def frames(self) -> Iterator[LogFrame]:
        """The frames of the log, read again from its file (bounded memory)."""
        return iter(scan_log(self.path, self.db))

    def of(self, name: str) -> list[LogFrame]:
        """The decoded frames of message ``name``, in order (read again: for small logs)."""
        return [f for f in self.frames() if f.name == name and f.values is not None]

    def series(self, name: str, signal: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(t, values)`` of one signal over the decoded frames of its message (kept if it
        was asked for, else read again)."""
        key = (name, signal)
        if key not in self.kept:
            again = read_log(self.path, self.db, signals=[key])
            self.kept[key] = again.kept[key]
        t, v = self.kept[key]
        return np.array(t, dtype=np.float64), np.array(v, dtype=np.float64)

    def clock_fault(self) -> str | None:
        """Why this log's time stamps are no time axis to measure on (they go backwards,
        or one is not a finite number), or None."""
        parts = []
        if self.backwards.count:
            p, t, before = self.backwards.first[0]
            parts.append(
                f"its time stamps go backwards ({self.unit} {p}: {t:.6f} s after {before:.6f} s)"
            )
        if self.not_finite.count:
            p, t, _ = self.not_finite.first[0]
            parts.append(f"a time stamp is not a finite number ({self.unit} {p}: {t})")
        return "; ".join(parts) or None

    def problems(self) -> list[str]:
        """What went wrong reading the log, one line each (empty: nothing)."""
        out = []
        if self.bad_line_count:
            lines = ", ".join(map(str, self.bad_lines))
            more = self.bad_line_count - len(self.bad_lines)
            out.append(
                f"{self.bad_line_count} line(s) not understood and skipped: {lines}"
                + (f" and {more} more" if more > 0 else "")
                + f" (first: {self.first_bad_line!r})"
            )
        if self.stopped:
            out.append(self.stopped)
        if self.backwards.count:
            first = ", ".join(
                f"{self.unit} {p} ({t:.6f} s after {b:.6f} s)" for p, t, b in self.backwards.first
            )
            more = self.backwards.count - len(self.backwards.first)
            out.append(
                f"time goes backwards {self.backwards.count} time(s): {first}"
                + (f" and {more} more" if more > 0 else "")
            )
        if self.not_finite.count:
            out.append(
                f"{self.not_finite.count} frame(s) with a time stamp that is not a finite "
                f"number: {self.not_finite.where(self.unit)}"
            )
        if self.negative.count:
            out.append(
                f"{self.negative.count} frame(s) with a negative time stamp: "
                f"{self.negative.where(self.unit)}"
            )
        for g in self.gaps:
            what = f"id {g.id_text}" + (f" ({g.name})" if g.name else "")
            out.append(
                f"{what}: {g.count} gap(s) longer than {GAP_CYCLES} x its "
                f"{g.cycle_s * 1e3:g} ms cycle, the longest {g.longest_s:.6f} s before "
                f"{self.unit} {g.position}"
            )
        for (frame_id, name, problem), n in sorted(self.undecodable.items()):
            what = f"id {frame_id}" + (f" ({name})" if name else "")
            out.append(f"{what}: {n} frame(s) not decoded: {problem}")
        for kind, n in sorted(self.skipped.items()):
            out.append(f"{n} {kind} frame(s) skipped")
        return out

    def _find_gaps(self) -> None:
        """Per id, the forward steps between finite stamps longer than ``GAP_CYCLES`` of
        its cycle: the DBC's, or its median interval in the log if that is longer (a bench
        run with a slower ECU or sensor period than the DBC's is not one long gap)."""
        self.gaps = []
        for key in sorted(self.ids):
            track = self.ids[key]
            t = np.frombuffer(track.t, dtype=np.float64) if track.t else np.zeros(0)
            finite = np.flatnonzero(np.isfinite(t))
            if finite.size < 2:
                continue
            dt = np.diff(t[finite])
            forward = dt[dt > 0]
            cycle = max(track.cycle_s or 0.0, float(np.median(forward)) if forward.size else 0.0)
            if cycle <= 0:
                continue
            over = np.flatnonzero(dt > GAP_CYCLES * cycle)
            if over.size == 0:
                continue
            longest = int(over[np.argmax(dt[over])])
            self.gaps.append(
                Gap(
                    track.id_text,
                    track.name,
                    cycle,
                    int(over.size),
                    float(dt[longest]),
                    int(track.positions[int(finite[longest + 1])]),
                )
            )


class LogScan:
    """The frames of one log, streamed: iterate it once; ``log`` fills as it goes and is
    complete (gaps included) when the iteration ends. ``LogError`` at once if the file is
    missing, at the end if it held no frame."""

    def __init__(
        self,
        path: str | Path,
        db: Database,
        signals: Iterable[tuple[str, str]] = (),
    ) -> None:
        path = Path(path)
        if not path.is_file():
            raise LogError(
                f"{path}: no such log file" if not path.exists() else f"{path}: not a file"
            )
        self.log = DecodedLog(path, db, unit="line" if _is_candump(path) else "frame")
        self._decoder = _Decoder(db, self.log, signals)
        self._used = False

    def __iter__(self) -> Iterator[LogFrame]:
        if self._used:
            raise RuntimeError("a LogScan is iterated once")
        self._used = True
        log, add = self.log, self._decoder.add
        for position, msg in _messages(log.path, log):
            frame = add(position, msg)
            if frame is not None:
                yield frame
        if not log.frame_count:
            why = "; ".join(log.problems()) or "it is empty"
            raise LogError(f"{log.path}: no CAN frame could be read ({why})")
        log._find_gaps()


def scan_log(
    path: str | Path,
    db: Database,
    *,
    signals: Iterable[tuple[str, str]] = (),
) -> LogScan:
    """Stream ``path`` (its format from its suffix, as python-can's ``LogReader`` picks it),
    decoded with ``db``; keep the series of the ``signals`` ``(message, signal)`` in its
    ``log``."""
    return LogScan(path, db, signals)


def read_log(
    path: str | Path,
    db: Database,
    *,
    signals: Iterable[tuple[str, str]] = (),
) -> DecodedLog:
    """Read and decode ``path`` to its end (see ``scan_log``). ``LogError`` if it cannot be
    opened or holds no frame at all."""
    scan = scan_log(path, db, signals=signals)
    for _ in scan:
        pass
    return scan.log


class FrameDecoder:
    """One frame's bytes to its message, its values, or why not, as a receiver without the
    SecOC key sees them: the DBC's message by id and id format, its length, E2E profile 2
    (``pump_dbc.E2EReceiver`` per protected message, its alive counter carried from frame
    to frame) and cantools' decode. The log reader and ``hilbench monitor`` decode with it."""

    def __init__(self, db: Database) -> None:
        self.receivers: dict[int, pump_dbc.E2EReceiver] = {}
        self.messages = {(m.frame_id, m.is_extended_frame): m for m in db.messages}
        for m in db.messages:
            codec = pump_dbc.FrameCodec(db, m.name)
            if codec.protected:
                # E2E only: a log's reader has no SecOC key (a run's may have been its own)
                self.receivers[m.frame_id] = pump_dbc.E2EReceiver(codec, authenticate=False)

    def decode(
        self, frame_id: int, extended: bool, data: bytes
    ) -> tuple[Message | None, dict[str, Any] | None, str | None, E2EStatus | None]:
        """``(message, values, problem, e2e)``: the DBC's message (None: unknown id), the
        raw values (numbers, not choice names; None if not decoded), why not decoded
        (``problem``), and the E2E status of a protected message (else None)."""
        message = self.messages.get((frame_id, extended))
        if message is None:
            return None, None, "unknown id (not in the DBC)", None
        if len(data) != message.length:
            return message, None, f"wrong length {len(data)} (the DBC says {message.length})", None
        receiver = None if extended else self.receivers.get(frame_id)
        status = None if receiver is None else receiver.check(data)
        if status is E2EStatus.WRONG_CRC:
            return message, None, "wrong E2E CRC", status
        try:
            values = dict(cast("dict[str, Any]", message.decode(data, decode_choices=False)))
        except Exception as err:
            return message, None, f"does not decode: {err}", status
        return message, values, None, status


class _Decoder:
    def __init__(
        self,
        db: Database,
        log: DecodedLog,
        signals: Iterable[tuple[str, str]],
    ) -> None:
        self.db = db
        self.log = log
        self.frames = FrameDecoder(db)
        #: message name -> [(signal, t array, value array)]
        self.keep: dict[str, list[tuple[str, array[float], array[float]]]] = {}
        for name, signal in signals:
            t, v = log.kept.setdefault((name, signal), (array("d"), array("d")))
            self.keep.setdefault(name, []).append((signal, t, v))
        self.last = math.nan  # the last finite stamp

    def _clock(self, position: int, t: float) -> str | None:
        log = self.log
        if not math.isfinite(t):
            log.not_finite.add(position, t)
            return "not finite"
        fault = None
        if t < self.last:
            log.backwards.add(position, t, self.last)
            fault = "backwards"
        if t < 0:
            log.negative.add(position, t)
            fault = fault or "negative"
        if log.first_t is None:
            log.first_t = t
        self.last = log.last_t = t
        return fault

    def add(self, position: int, msg: can.Message) -> LogFrame | None:
        log = self.log
        t = float(msg.timestamp)
        clock = self._clock(position, t)
        if msg.is_error_frame:
            log.skipped["error"] += 1
            return None
        if msg.is_remote_frame:
            log.skipped["remote"] += 1
            return None
        if clock == "not finite":
            t = math.nan
        log.frame_count += 1
        data = bytes(msg.data)
        frame_id, ext = msg.arbitration_id, msg.is_extended_id
        key = (ext, frame_id)
        message, values, problem, status = self.frames.decode(frame_id, ext, data)
        name = None if message is None else message.name
        track = log.ids.get(key)
        if track is None:
            id_text = f"{frame_id:08X}" if ext else f"{frame_id:03X}"
            cycle = None if message is None else pump_dbc.cycle_time_s(message)
            track = log.ids[key] = IdTrack(id_text, name, cycle)
        track.t.append(t)
        track.positions.append(position)
        e2e = None
        if status is not None and message is not None:
            e2e = status.value
            counts = log.e2e.get(message.name)
            if counts is None:
                counts = log.e2e[message.name] = Counter()
            counts[e2e] += 1
        if problem is not None:
            log.undecodable[(track.id_text, name, problem)] += 1
        elif name is not None and values is not None:
            for signal, ts, vs in self.keep.get(name, ()):
                if signal in values:
                    ts.append(t)
                    vs.append(float(values[signal]))
        return LogFrame(t, frame_id, ext, data, name, values, problem, e2e, msg, position, clock)


def _is_candump(path: Path) -> bool:
    return path.suffix.lower() == ".log"


def _messages(path: Path, log: DecodedLog) -> Iterator[tuple[int, can.Message]]:
    """``(position, message)`` of every message python-can reads from ``path``."""
    if _is_candump(path):
        yield from _candump_lines(path, log)
        return
    try:
        reader = can.LogReader(str(path))
    except (ValueError, ImportError) as err:  # an unknown suffix, a missing optional package
        raise LogError(f"{path}: cannot read this log format: {err}") from None
    except OSError as err:
        raise LogError(f"{path}: cannot open: {err.strerror or err}") from None
    except Exception as err:
        detail = f"{type(err).__name__}: {err}".rstrip(": ")
        raise LogError(f"{path}: not a readable {path.suffix} log: {detail}") from None
    n = 0
    try:
        for msg in reader:
            n += 1
            yield n, msg
    except Exception as err:
        log.stopped = f"reading stopped after {n} frame(s): {type(err).__name__}: {err}".rstrip(
            ": "
        )
    else:
        log.stopped = _blf_cut(path, reader, n, log.last_t)
    finally:
        reader.stop()


def _blf_cut(path: Path, reader: object, n: int, last_t: float | None) -> str | None:
    """Where a ``.blf`` file was cut short, or None. python-can's reader ends quietly at a
    cut (a partial zlib container decompresses as far as it goes), so the header the
    writer left is the witness: the file's size it promised (the object count is not: a
    tool's file may hold objects python-can skips)."""
    if not isinstance(reader, can.BLFReader):
        return None
    size = path.stat().st_size
    promised, objects = int(reader.file_size), int(reader.object_count)
    if size >= promised:
        return None
    return (
        f"the file is cut short: its header promises {promised} bytes and {objects} "
        f"objects, it has {size} bytes; reading stopped after {n} frame(s)"
        + ("" if last_t is None else f", the last at t = {last_t:.6f} s")
    )


class _Lines:
    """The lines of an open text file, one at a time, ending at ``\\n`` only, counted
    (``number``: the 1-based number of the last line handed out). A line longer than
    ``MAX_LINE`` is read past in pieces and handed out as one that never parses."""

    _NEVER_PARSES = "\x00\n"

    def __init__(self, file: IO[str]) -> None:
        self.file = file
        self.number = 0
        self.text = ""  # the last line handed out (at most MAX_LINE characters)

    def __iter__(self) -> Iterator[str]:
        return self

    def __next__(self) -> str:
        line = self.file.readline(MAX_LINE)
        if not line:
            raise StopIteration
        self.number += 1
        self.text = line
        if len(line) == MAX_LINE and not line.endswith("\n"):
            while (rest := self.file.readline(MAX_LINE)) and not rest.endswith("\n"):
                pass
            return self._NEVER_PARSES
        return line

    def close(self) -> None:
        pass  # the file is its opener's to close


def _candump_lines(path: Path, log: DecodedLog) -> Iterator[tuple[int, can.Message]]:
    """candump ``-L`` text, line by line: python-can's parser on each run of good lines, a
    bad line skipped and reported (so a capture cut off mid-line still reads)."""
    try:
        file = open(path, encoding="utf-8", errors="replace", newline="\n")  # noqa: SIM115
    except OSError as err:
        raise LogError(f"{path}: cannot open: {err.strerror or err}") from None
    with file:
        source = _Lines(file)
        while True:
            try:
                for msg in can.CanutilsLogReader(cast("TextIO", source)):
                    yield source.number, msg
                return
            except OSError as err:
                raise LogError(
                    f"{path}: cannot read line {source.number + 1}: {err.strerror or err}"
                ) from None
            except Exception:
                log.bad_line_count += 1
                if len(log.bad_lines) < _MAX_REPORTED_LINES:
                    log.bad_lines.append(source.number)
                if not log.first_bad_line:
                    log.first_bad_line = source.text.strip()[:60]
