"""Reading a CAN log back: any format python-can's ``LogReader`` reads, decoded with a DBC.

The one reader behind ``hilbench metrics``, ``dump``, ``replay`` and ``diff``. It reads what
the bench writes (candump ``-L`` text), ``candump -L`` captures from a real or virtual bus,
and the other formats python-can reads (``.asc``, ``.blf``, ``.trc``, ``.csv``, ...), and it
never hides a frame: every frame is kept, decoded where the DBC can, with the reason where
it cannot (an id the DBC does not know, the wrong length, a bad E2E CRC), and the reasons
are counted per id. A log that is damaged is read as far as it can be:

- candump text (``.log``) is line by line: a line python-can cannot parse (garbage, a line
  cut off by an interrupted capture) is skipped and reported with its number;
- in the other formats a parse error ends the reading at that point (their readers keep
  state across lines, or are binary); what was read before it is kept and the stop is
  reported.

Only a log with nothing readable in it, or that cannot be opened, is an error
(``LogError``, one line naming the file). E2E (profile 2) is checked per protected message
as a receiver would (``pump_dbc.E2EReceiver``): counter gaps, repeats and CRC errors are
counted, and a frame that fails its CRC is not decoded. A command's SecOC MAC is not checked
(the reader has no key); its Freshness and Mac are decoded like any signal.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO, cast

import can
import numpy as np
from cantools.database.can import Database
from numpy.typing import NDArray

import pump_dbc
from pump_dbc import E2EStatus

from .errors import LogError

__all__ = ["DecodedLog", "LogFrame", "read_log"]

#: Most lines of a damaged log reported one by one; the rest are counted.
_MAX_REPORTED_LINES = 10


@dataclass(frozen=True)
class LogFrame:
    """One frame of a log, as read and (where the DBC can) decoded."""

    t: float  #: time stamp, s (the log's own time base)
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

    @property
    def id_text(self) -> str:
        """The id as candump prints it: 3 hex digits, or 8 for an extended id."""
        return f"{self.frame_id:08X}" if self.extended else f"{self.frame_id:03X}"


@dataclass
class DecodedLog:
    """A whole log: its frames in file order and what could not be read or decoded."""

    path: Path
    frames: list[LogFrame]
    #: (id text, message name or None, problem) -> frames not decoded for that reason
    undecodable: Counter[tuple[str, str | None, str]]
    #: message name -> E2E status value -> frames (protected messages only)
    e2e: dict[str, Counter[str]]
    #: line numbers (text formats) python-can could not parse, at most ``_MAX_REPORTED_LINES``
    bad_lines: list[int]
    bad_line_count: int = 0  #: all of them
    first_bad_line: str = ""  #: the text of the first one (shortened)
    #: where and why reading stopped early (a format read as a whole), else None
    stopped: str | None = None
    skipped: Counter[str] = field(default_factory=Counter)  #: error/remote frames

    def of(self, name: str) -> list[LogFrame]:
        """The decoded frames of message ``name``, in order."""
        return [f for f in self.frames if f.name == name and f.values is not None]

    def series(self, name: str, signal: str) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(t, values)`` of one signal over the decoded frames of its message."""
        frames = [f for f in self.of(name) if signal in (f.values or {})]
        t = np.fromiter((f.t for f in frames), dtype=np.float64, count=len(frames))
        v = np.fromiter(
            (float(f.values[signal]) for f in frames if f.values is not None),
            dtype=np.float64,
            count=len(frames),
        )
        return t, v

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
        for (frame_id, name, problem), n in sorted(self.undecodable.items()):
            what = f"id {frame_id}" + (f" ({name})" if name else "")
            out.append(f"{what}: {n} frame(s) not decoded: {problem}")
        for kind, n in sorted(self.skipped.items()):
            out.append(f"{n} {kind} frame(s) skipped")
        return out


def read_log(path: str | Path, db: Database) -> DecodedLog:
    """Read and decode ``path`` (its format from its suffix, as python-can's ``LogReader``
    picks it). ``LogError`` if it cannot be opened or holds no frame at all."""
    path = Path(path)
    if not path.is_file():
        raise LogError(f"{path}: no such log file" if not path.exists() else f"{path}: not a file")
    log = DecodedLog(path, [], Counter(), {}, [])
    decoder = _Decoder(db, log)
    for msg in _messages(path, log):
        decoder.add(msg)
    if not log.frames:
        why = "; ".join(log.problems()) or "it is empty"
        raise LogError(f"{path}: no CAN frame could be read ({why})")
    return log


class _Decoder:
    def __init__(self, db: Database, log: DecodedLog) -> None:
        self.db = db
        self.log = log
        self.receivers: dict[int, pump_dbc.E2EReceiver] = {}
        self.messages = {(m.frame_id, m.is_extended_frame): m for m in db.messages}
        for m in db.messages:
            codec = pump_dbc.FrameCodec(db, m.name)
            if codec.protected:
                # E2E only: a log's reader has no SecOC key (a run's may have been its own)
                self.receivers[m.frame_id] = pump_dbc.E2EReceiver(codec, authenticate=False)

    def add(self, msg: can.Message) -> None:
        log = self.log
        if msg.is_error_frame:
            log.skipped["error"] += 1
            return
        if msg.is_remote_frame:
            log.skipped["remote"] += 1
            return
        data = bytes(msg.data)
        key = (msg.arbitration_id, msg.is_extended_id)
        message = self.messages.get(key)
        frame_id, ext = msg.arbitration_id, msg.is_extended_id
        id_text = f"{frame_id:08X}" if ext else f"{frame_id:03X}"
        values: dict[str, Any] | None = None
        problem = e2e = None
        name = None if message is None else message.name
        if message is None:
            problem = "unknown id (not in the DBC)"
        elif len(data) != message.length:
            problem = f"wrong length {len(data)} (the DBC says {message.length})"
        else:
            receiver = None if ext else self.receivers.get(frame_id)
            status = None if receiver is None else receiver.check(data)
            if status is not None:
                e2e = status.value
                self.log.e2e.setdefault(message.name, Counter())[e2e] += 1
            if status is E2EStatus.WRONG_CRC:
                problem = "wrong E2E CRC"
            else:
                try:
                    values = dict(
                        cast("dict[str, Any]", message.decode(data, decode_choices=False))
                    )
                except Exception as err:
                    problem = f"does not decode: {err}"
        if problem is not None:
            log.undecodable[(id_text, name, problem)] += 1
        t = float(msg.timestamp)
        if not math.isfinite(t):
            t = math.nan
        log.frames.append(LogFrame(t, frame_id, ext, data, name, values, problem, e2e, msg))


class _Lines:
    """The lines of a text log from ``start``, counting what a reader has taken."""

    def __init__(self, lines: list[str], start: int) -> None:
        self.lines = lines
        self.next = start  # index of the next line to hand out

    def __iter__(self) -> Iterator[str]:
        return self

    def __next__(self) -> str:
        if self.next >= len(self.lines):
            raise StopIteration
        line = self.lines[self.next]
        self.next += 1
        return line

    def close(self) -> None:
        pass


def _messages(path: Path, log: DecodedLog) -> Iterable[can.Message]:
    if path.suffix.lower() == ".log":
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
            yield msg
    except Exception as err:
        log.stopped = f"reading stopped after {n} frame(s): {type(err).__name__}: {err}".rstrip(
            ": "
        )
    else:
        log.stopped = _blf_cut(path, reader, n, log.frames[-1].t if log.frames else None)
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


def _candump_lines(path: Path, log: DecodedLog) -> Iterable[can.Message]:
    """candump ``-L`` text, line by line: python-can's parser on each run of good lines, a
    bad line skipped and reported (so a capture cut off mid-line still reads)."""
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as err:
        raise LogError(f"{path}: cannot open: {err.strerror or err}") from None
    lines = text.splitlines(keepends=True)
    start = 0
    while start < len(lines):
        source = _Lines(lines, start)
        try:
            yield from can.CanutilsLogReader(cast("TextIO", source))
            return
        except Exception:
            bad = source.next  # 1-based number of the line it was parsing
            log.bad_line_count += 1
            if len(log.bad_lines) < _MAX_REPORTED_LINES:
                log.bad_lines.append(bad)
            if not log.first_bad_line:
                log.first_bad_line = lines[bad - 1].strip()[:60]
            start = bad
