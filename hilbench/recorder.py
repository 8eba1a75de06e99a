"""The recorder: every frame on the bus to a log, and what the metrics need from them.

It is one python-can ``Listener``: ``can.Logger`` picks the writer from the file's suffix
(``.log``: the candump ``-L`` format that ``cantools decode``, ``canplayer`` and python-can's
``LogReader`` read). It has two ways of keeping what the metrics need:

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
import os
from array import array
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Message

from .columns import packed_signal_column, signal_column
from .errors import ConfigError, OutputError
from .outputs import check_no_symlink, cut_to_last_line, log_started, write_error
from .traffic import TrafficStats

__all__ = ["Recorder"]


class _NoLog(can.Listener):
    """The writer for ``os.devnull``: a log nobody keeps is not formatted at all (writing
    the candump lines is about a tenth of a run; ``hilbench sweep`` keeps no logs unless
    asked)."""

    def on_message_received(self, msg: can.Message) -> None:
        pass

    def stop(self) -> None:
        pass


def _open_writer(path: Path) -> can.Listener:
    """``can.Logger(path)``, without its cost for a candump log: ``can.Logger`` reads every
    installed package's entry points on each call (about 3 ms, some 6 % of a 5 s run at
    10 ms, which a sweep of thousands of runs pays each time), and for ``.log`` it always
    returns ``CanutilsLogWriter`` (a plugin cannot take a built-in suffix), so that is
    built directly: the same class with the same arguments, the same bytes. ``os.devnull``:
    no log at all."""
    if path == Path(os.devnull):
        return _NoLog()
    if path.suffix == ".log":
        return can.CanutilsLogWriter(path)
    return can.Logger(str(path))


class Recorder(can.Listener):
    """Writes every frame to ``path`` and keeps (or can recover) what the metrics need."""

    def __init__(
        self,
        path: str | Path,
        level_message: Message,
        level_signal: str = "Level",
        *,
        traffic: TrafficStats | None = None,
    ):
        """``traffic``: stream every frame into it and keep nothing per frame here.
        ``path`` ``os.devnull``: no log (then there is none to read back: not with ``traffic``)."""
        self.path = Path(path)
        if traffic is not None and self.path == Path(os.devnull):
            raise ConfigError(
                "a streaming recorder reads the level back from its log: "
                f"give a file, not {os.devnull}"
            )
        check_no_symlink(self.path)  # open() would write where the link points
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = _open_writer(self.path)
        except ValueError as err:  # python-can names the suffixes it writes
            raise ConfigError(f"{self.path}: {err}") from err
        except OSError as err:
            raise write_error(self.path, err) from err
        log_started(self.path)
        self._stopped = False
        #: Why the log could not be written on (a full disk), once it could not.
        self.failure: OutputError | None = None
        self._write = self._writer.on_message_received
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

    def _stream(self, msg: can.Message) -> None:
        try:
            self._write(msg)
        except OSError as err:
            self._failed(err)
        self._add(msg.timestamp, msg.arbitration_id, msg.data)  # read, not kept: no copy

    def stop(self) -> None:
        """Flush and close the log (idempotent)."""
        if self._stopped:
            return
        try:
            self._writer.stop()
        except OSError as err:
            self._failed(err)
        self._stopped = True

    def _failed(self, err: OSError) -> OutputError:
        """The log cannot be written on (a full disk): close it, cut it back to its last
        whole line, and raise the one line that says so."""
        self._stopped = True
        self._write = _NoLog().on_message_received  # frames handed on after this: not written
        # The buffer that did not fit is dropped; the file is closed regardless.
        with contextlib.suppress(OSError, ValueError):
            self._writer.stop()
        cut_to_last_line(self.path)
        self.failure = write_error(self.path, err, "the log (it ends at its last whole line)")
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
            with can.LogReader(str(self.path)) as reader:
                for msg in reader:
                    if msg.arbitration_id == self._level_id and len(msg.data) == n:
                        t_read.append(msg.timestamp)
                        payloads.append(bytes(msg.data))
            return np.asarray(t_read, dtype=float), signal_column(
                self._level, self._level_signal, payloads
            )
        t = np.array(self._t, dtype=float)
        return t, packed_signal_column(self._level, self._level_signal, self._packed)
