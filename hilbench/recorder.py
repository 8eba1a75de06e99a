"""The recorder: every frame on the bus to a log, and what the metrics need from them.

It is one python-can ``Listener`` writing the log in the format its suffix names
(``log_format``): ``.log``, the candump ``-L`` format that ``cantools decode``, ``canplayer``
and python-can's ``LogReader`` read (the default), or python-can's writers for ``.asc``,
``.blf``, ``.csv``, ``.mf4`` and ``.trc``. Every log of the bench (``hilbench run``, real time,
``paper``, ``sweep``, ``tune``, the fixture) is written here. It has two ways of keeping what
the metrics need:

- in memory (virtual time, the default): a count per id (a dict of a few entries, whatever
  the run's length) and, per level frame, its timestamp and its payload packed into one
  ``array``/``bytearray`` (16 bytes a frame, no object per frame). Decoding waits for the
  end of the run, where numpy does it for all level frames at once;
- streaming (real time, with ``traffic``): nothing per frame stays in memory. Counts,
  lost frames and timing go into a fixed-size ``TrafficStats``; the level series is read
  back from the log once the run is over. A run of hours uses the memory of a run of
  seconds, and the log on disk is the only record, as with ``candump -L``.
"""

from __future__ import annotations

import contextlib
import importlib.util
import os
from array import array
from copy import copy
from datetime import UTC, datetime
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Message

from .columns import packed_signal_column, signal_column
from .errors import ConfigError, OutputError
from .interrupt import deferred
from .outputs import (
    check_no_symlink,
    cut_to_last_line,
    log_started,
    replace_with,
    temporary_beside,
    write_error,
)
from .settings import LOG_FORMATS
from .traffic import TrafficStats

__all__ = ["Recorder", "log_format"]


class _NoLog(can.Listener):
    """The writer for ``os.devnull``: a log nobody keeps is not formatted at all (writing
    the candump lines is about a tenth of a run; ``hilbench sweep`` keeps no logs unless
    asked)."""

    def on_message_received(self, msg: can.Message) -> None:
        pass

    def stop(self) -> None:
        pass


#: What a log's file holds when a write fails half way (a full disk), by format.
_CUT = {
    "blf": "the log (it ends at its last whole container of frames)",
    "mf4": "the log (an MF4 file is written whole when the run ends: none was)",
}
_TEXT_CUT = "the log (it ends at its last whole line)"


def log_format(path: str | Path, option: str = "the log") -> str:
    """The format of a log written to ``path``, from its suffix (``mf4``, ``log``, ...);
    ``ConfigError`` naming ``option`` and the accepted suffixes if it is not one, or if
    it is MF4 and asammdf is missing. ``os.devnull``: ``log`` (none is written)."""
    p = Path(path)
    if p == Path(os.devnull):
        return "log"
    fmt = p.suffix.lower().removeprefix(".")
    if fmt not in LOG_FORMATS:
        accepted = ", ".join(f".{f}" for f in LOG_FORMATS)
        raise ConfigError(
            f"{option} {p}: cannot write a log with the suffix {p.suffix!r} (accepted: {accepted})"
            if p.suffix
            else f"{option} {p}: give the log a suffix for its format ({accepted})"
        )
    if fmt == "mf4" and importlib.util.find_spec("asammdf") is None:
        raise ConfigError(
            f"{option} {p}: an MF4 log needs asammdf: pip install asammdf "
            "(or pip install hilbench[mf4])"
        )
    return fmt


class _AscWriter(can.ASCWriter):
    """python-can's ``ASCWriter`` with the measurement's start at the log's time 0: the
    ``date`` line and ``Begin Triggerblock`` say ``zero_s`` (epoch seconds; local time, as
    python-can writes them), and the times in the file are seconds since the frame stamp
    ``base_s`` (not since the first frame, nor the clock's now when the file was opened)."""

    def __init__(self, path: Path, zero_s: float, base_s: float) -> None:
        self._zero = datetime.fromtimestamp(zero_s)
        super().__init__(path)
        self.started = self.last_timestamp = base_s
        self.file.write(f"Begin Triggerblock {self._format_header_datetime(self._zero)}\n")
        self.header_written = True
        self.log_event("Start of measurement")

    def _format_header_datetime(self, dt: datetime) -> str:
        return super()._format_header_datetime(self._zero)


class _Mf4Writer(can.Listener):
    """python-can's ``MF4Writer`` into a temporary file beside ``path``, renamed over it
    once whole (``stop``): an MF4 file is valid only once asammdf has saved it, so a reader
    sees a whole log or none (``hilbench.outputs.write_atomic``'s rule). Its time 0 (the
    header's start time) is ``zero_s`` (python-can takes the clock's now, so virtual times
    came out at -1.8e9 s); the frames' times are seconds since the stamp ``base_s``."""

    def __init__(self, path: Path, zero_s: float, base_s: float) -> None:
        self.path = path
        self._tmp: Path | None = temporary_beside(path)
        # Opened by name: asammdf's save names the file it writes.
        self._file = open(self._tmp, "w+b")  # noqa: SIM115 (closed by the writer's stop)
        try:
            self._writer = can.MF4Writer(self._file)
        except BaseException:
            self._discard()
            raise
        # python-can keeps the start in private fields (python-can 4.x, pinned <5).
        self._writer._mdf.header.start_time = datetime.fromtimestamp(zero_s, UTC)
        self._writer._start_time = self._writer.last_timestamp = base_s
        self.on_message_received = self._writer.on_message_received  # type: ignore[method-assign]

    def on_message_received(self, msg: can.Message) -> None:  # replaced in __init__
        self._writer.on_message_received(msg)

    def stop(self) -> None:
        """Save the file and rename it over ``path`` (idempotent); on an error nothing is
        left but an older file at ``path``, if any."""
        if self._tmp is None:
            return
        try:
            self._writer.stop()
            replace_with(self.path, self._tmp)
        except BaseException:
            self._discard()
            raise
        self._tmp = None

    def _discard(self) -> None:
        with contextlib.suppress(OSError, ValueError):
            self._file.close()
        if self._tmp is not None:
            with contextlib.suppress(OSError):
                self._tmp.unlink()
        self._tmp = None


#: Formats whose file holds times relative to its header's start: they are handed the
#: run's own stamps (no sum with an epoch start, which would round them to 2.4e-7 s).
_RELATIVE = ("asc", "mf4")


def _open_writer(path: Path, zero_s: float = 0.0, base_s: float = 0.0) -> can.Listener:
    """The writer for ``path``'s format, its time 0 (the header's start, where the format
    has one: ASC, BLF, MF4) at ``zero_s`` (epoch seconds); ``_RELATIVE`` formats get
    stamps whose time 0 is ``base_s``, the others stamps on ``zero_s``'s clock. Built
    directly, not through ``can.Logger``, which reads every installed package's entry
    points on each call (about 3 ms, some 6 % of a 5 s run at 10 ms, which a sweep of
    thousands of runs pays each time), and could not set the start. ``os.devnull``: no
    log at all."""
    if path == Path(os.devnull):
        return _NoLog()
    fmt = log_format(path)
    if fmt == "log":
        return can.CanutilsLogWriter(path)
    if fmt == "asc":
        return _AscWriter(path, zero_s, base_s)
    if fmt == "blf":
        writer = can.BLFWriter(path)
        # BLF's header holds its start to the millisecond (none before 1990: a virtual log
        # reads back from 0); the frames' times are nanoseconds since it.
        writer.start_timestamp = int(zero_s * 1000) / 1000
        return writer
    if fmt == "mf4":
        return _Mf4Writer(path, zero_s, base_s)
    if fmt == "csv":
        return can.CSVWriter(path)
    return can.TRCWriter(path)


class Recorder(can.Listener):
    """Writes every frame to ``path`` and keeps (or can recover) what the metrics need."""

    def __init__(
        self,
        path: str | Path,
        level_message: Message,
        level_signal: str = "Level",
        *,
        traffic: TrafficStats | None = None,
        offset_s: float = 0.0,
        zero_s: float | None = None,
    ):
        """``traffic``: stream every frame into it and keep nothing per frame here.
        ``path`` ``os.devnull``: no log (then there is none to read back: not with ``traffic``).
        The format is the suffix's (``log_format``). ``offset_s``: added to every frame's
        stamp in the log (virtual time logged on the wall clock: the run's start, epoch
        seconds); what the recorder keeps and reads back stays on the run's time base.
        ``zero_s``: the log's time 0 where its header holds one (ASC, BLF, MF4), epoch
        seconds; default ``offset_s``."""
        self.path = Path(path)
        self.format = log_format(self.path)
        self.offset_s = offset_s
        zero = offset_s if zero_s is None else zero_s
        base = zero - offset_s  # the stamp, as this recorder is handed it, at the log's 0
        if traffic is not None and self.path == Path(os.devnull):
            raise ConfigError(
                "a streaming recorder reads the level back from its log: "
                f"give a file, not {os.devnull}"
            )
        check_no_symlink(self.path)  # open() would write where the link points
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = _open_writer(self.path, zero, base)
        except OSError as err:
            raise write_error(self.path, err) from err
        if self.format != "mf4":  # an MF4 file is recorded once whole (``_Mf4Writer.stop``)
            log_started(self.path)
        # ASC is read back (python-can's ``ASCReader``) in seconds since its start; the
        # others with the offset.
        self._read_back_s = base if self.format == "asc" else -offset_s
        self._stopped = False
        #: Why the log could not be written on (a full disk), once it could not.
        self.failure: OutputError | None = None
        self._write = self._writer.on_message_received
        if offset_s and self.format not in _RELATIVE:
            self._write = self._shifted
        self._level = level_message
        self._level_signal = level_signal
        self._level_id = level_message.frame_id
        self._level_length = level_message.length
        self._counts: dict[int, int] = {}
        self._t = array("d")
        self._packed = bytearray()  # the level frames' payloads, end to end
        self.traffic = traffic
        if traffic is not None:
            self._add = traffic.add
            self.on_message_received = self._stream  # type: ignore[method-assign]

    def on_message_received(self, msg: can.Message) -> None:
        try:
            self._write(msg)
        except OSError as err:
            self._failed(err)
        frame_id = msg.arbitration_id
        counts = self._counts
        counts[frame_id] = counts.get(frame_id, 0) + 1
        # A frame on the level's id with another length is not a level frame (another
        # node's, on the bus the harness shares): left out, never decoded.
        if frame_id == self._level_id and len(msg.data) == self._level_length:
            self._t.append(msg.timestamp)
            self._packed += msg.data

    def _shifted(self, msg: can.Message) -> None:
        """Write ``msg`` at its stamp plus ``offset_s``, on a copy: the bus hands the same
        message to every listener, and the recorder keeps the run's time."""
        out = copy(msg)
        out.timestamp = msg.timestamp + self.offset_s
        self._writer.on_message_received(out)

    def _stream(self, msg: can.Message) -> None:
        try:
            self._write(msg)
        except OSError as err:
            self._failed(err)
        self._add(msg.timestamp, msg.arbitration_id, msg.data)  # read, not kept: no copy

    def stop(self) -> None:
        """Flush and close the log (idempotent). A binary log (BLF, MF4) is valid only
        once stopped: a signal arriving meanwhile waits for the end of it (``deferred``)."""
        if self._stopped:
            return
        with deferred():
            try:
                self._writer.stop()
            except OSError as err:
                self._failed(err)
            self._stopped = True

    def _failed(self, err: OSError) -> OutputError:
        """The log cannot be written on (a full disk): close it, cut a text log back to its
        last whole line (a BLF file keeps its whole containers; an MF4 file is none), and
        raise the one line that says so."""
        self._stopped = True
        self._write = _NoLog().on_message_received  # frames handed on after this: not written
        # The buffer that did not fit is dropped; the file is closed regardless.
        if isinstance(self._writer, _Mf4Writer):
            self._writer._discard()  # half an MF4 file is no file
        with contextlib.suppress(OSError, ValueError):
            self._writer.stop()
        if self.format not in _CUT:
            cut_to_last_line(self.path)
        self.failure = write_error(self.path, err, _CUT.get(self.format, _TEXT_CUT))
        raise self.failure from err

    def on_error(self, exc: Exception) -> None:
        """A ``can.Notifier``'s listener error: this recorder's own failure is kept (and
        raised by ``check`` once the run is over), any other is not handled here."""
        if exc is not self.failure:
            raise NotImplementedError

    def check(self) -> None:
        """Raise the failure to write the log, if there was one (a real-time run's
        recorder is fed in a ``can.Notifier``'s thread: the run ends, then says so)."""
        if self.failure is not None:
            raise self.failure

    def counts(self) -> dict[int, int]:
        """Frames per id."""
        if self.traffic is not None:
            return dict(self.traffic.counts_by_id)
        return dict(sorted(self._counts.items()))

    def level_series(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps in s, level in m) of the level frames, decoded with the DBC. When
        streaming, they are read back from the log: call after ``stop``. A frame on the
        level's id with another length is not a level frame (another node's, on the bus
        the harness shares): it is left out, never decoded."""
        n = self._level.length
        if self.traffic is not None:
            t_read: list[float] = []
            payloads: list[bytes] = []
            shift = self._read_back_s
            with can.LogReader(str(self.path)) as reader:
                for msg in reader:
                    if msg.arbitration_id == self._level_id and len(msg.data) == n:
                        t_read.append(msg.timestamp + shift)
                        payloads.append(bytes(msg.data))
            return np.asarray(t_read, dtype=float), signal_column(
                self._level, self._level_signal, payloads
            )
        t = np.array(self._t, dtype=float)
        return t, packed_signal_column(self._level, self._level_signal, self._packed)
