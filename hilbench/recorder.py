"""The recorder: every frame on the bus to a log, and what the metrics need from them.

It is one python-can ``Listener``: ``can.Logger`` picks the writer from the file's suffix
(``.log``: the candump ``-L`` format that ``cantools decode``, ``canplayer`` and python-can's
``LogReader`` read), and the recorder keeps, beside the log, each frame's id and the level
frames' payloads. Counting and decoding wait for the end of the run, where numpy does them
for all frames at once: per frame there are only two appends besides the log line.
"""

from __future__ import annotations

from array import array
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Message

from .columns import signal_column
from .errors import ConfigError

__all__ = ["Recorder"]


class Recorder(can.Listener):
    """Writes every frame to ``path`` and keeps the series the metrics are computed from."""

    def __init__(
        self,
        path: str | Path,
        level_message: Message,
        level_signal: str = "Level",
        *,
        keep_traffic: bool = False,
    ):
        """``keep_traffic``: also keep (timestamp, id, payload) of every frame, for
        ``hilbench.traffic`` (real-time runs; virtual time needs only the level)."""
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = can.Logger(str(self.path))
        except ValueError as err:  # python-can names the suffixes it writes
            raise ConfigError(f"{self.path}: {err}") from err
        except OSError as err:
            raise ConfigError(f"{self.path}: cannot write: {err.strerror}") from err
        self._write = self._writer.on_message_received
        self._level = level_message
        self._level_signal = level_signal
        self._level_id = level_message.frame_id
        self._ids = array("I")  # 32 bits: a CAN id has 29 at most
        self._append_id = self._ids.append
        self._t = array("d")
        self._payloads: list[bytes] = []
        #: (timestamp, id, payload) of every frame, if ``keep_traffic``.
        self.traffic: list[tuple[float, int, bytes]] | None = [] if keep_traffic else None

    def on_message_received(self, msg: can.Message) -> None:
        self._write(msg)
        frame_id = msg.arbitration_id
        self._append_id(frame_id)
        if frame_id == self._level_id:
            self._t.append(msg.timestamp)
            self._payloads.append(bytes(msg.data))
        if self.traffic is not None:
            self.traffic.append((msg.timestamp, frame_id, bytes(msg.data)))

    def stop(self) -> None:
        """Flush and close the log (idempotent)."""
        self._writer.stop()

    def counts(self) -> dict[int, int]:
        """Frames per id."""
        ids, n = np.unique(np.array(self._ids, dtype=np.uint32), return_counts=True)
        return {int(i): int(k) for i, k in zip(ids, n)}

    def level_series(self) -> tuple[np.ndarray, np.ndarray]:
        """(timestamps in s, level in m) of the level frames, decoded with the DBC."""
        t = np.frombuffer(self._t) if len(self._t) else np.empty(0)
        return t, signal_column(self._level, self._level_signal, self._payloads)
