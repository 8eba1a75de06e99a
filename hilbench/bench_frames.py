"""The frames of a ``hilbench.testing.Bench`` by name: what the bus delivered, kept and
decoded on demand (``FrameLog``), what ``bench.expect`` waits for (``Expectation``), and the
frames a test sends (``encode_frame``). See ``hilbench.testing`` for the rules on values.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can
import numpy as np
from cantools.database.can import Message, Signal
from cantools.database.errors import EncodeError

import pump_dbc

from .columns import signal_column
from .dbc import signal_named
from .errors import ConfigError

__all__ = ["Expectation", "Frame", "FrameLog", "encode_frame"]


@dataclass(frozen=True)
class Frame:
    """One decoded frame: its time (s), message name and signals (choices by name).
    ``frame["Signal"]`` is ``frame.signals["Signal"]``."""

    t: float
    name: str
    signals: dict[str, float | str]

    def __getitem__(self, signal: str) -> float | str:
        return self.signals[signal]


def _raw_choice(msg: Message, sig: Signal, name: str, where: str) -> int:
    choices = {str(v): int(k) for k, v in (sig.choices or {}).items()}
    if name not in choices:
        if not choices:
            raise ConfigError(
                f"{where}: {msg.name}.{sig.name} has no value table: give a number, not {name!r}"
            )
        raise ConfigError(
            f"{where}: {msg.name}.{sig.name} has no value {name!r} (one of {', '.join(choices)})"
        )
    return choices[name]


def _named(sig: Signal, value: float) -> float | str:
    """A decoded value, as its choice name where the DBC names it."""
    if sig.choices and float(value).is_integer() and int(value) in sig.choices:
        return str(sig.choices[int(value)])
    return value


def _decode(msg: Message, t: float, data: bytes) -> Frame:
    raw: dict[str, float] = msg.decode(data, decode_choices=False)  # type: ignore[assignment]
    return Frame(t, msg.name, {s.name: _named(s, raw[s.name]) for s in msg.signals})


class FrameLog(can.Listener):
    """Every frame's time and payload, per id, as the bus delivered them (decoded on demand).

    In real time a notifier thread appends while the test reads: a reader takes the
    shorter of the two lists, so it never sees a time without its payload."""

    def __init__(self) -> None:
        self.by_id: dict[int, tuple[list[float], list[bytes]]] = {}
        #: subtracted from the stamps on reading: in real time the bus stamps frames with
        #: the wall clock, and the bench's times are the tester's (0 at its runner's start)
        self.offset_s = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        entry = self.by_id.get(msg.arbitration_id)
        if entry is None:
            entry = self.by_id[msg.arbitration_id] = ([], [])
        entry[0].append(msg.timestamp)
        entry[1].append(bytes(msg.data))

    def get(self, frame_id: int, start: int = 0) -> tuple[list[float], list[bytes]]:
        """Times and payloads of the frames of ``frame_id`` from the ``start``-th on."""
        t, data = self.by_id.get(frame_id, ([], []))
        n = min(len(t), len(data))
        offset = self.offset_s
        return ([x - offset for x in t[start:n]] if offset else t[start:n]), data[start:n]

    def count(self, frame_id: int) -> int:
        t, data = self.by_id.get(frame_id, ([], []))
        return min(len(t), len(data))

    def _sized(self, msg: Message, start: int = 0) -> tuple[list[float], list[bytes]]:
        """``get``, without the frames on ``msg``'s id whose length is not ``msg``'s: they
        are not that message (another node's garbage on its id) and do not decode."""
        t, data = self.get(msg.frame_id, start)
        n = msg.length
        if all(len(d) == n for d in data):
            return t, data
        keep = [i for i, d in enumerate(data) if len(d) == n]
        return [t[i] for i in keep], [data[i] for i in keep]

    def latest(self, msg: Message) -> Frame | None:
        """The last ``msg`` frame, decoded; None before the first."""
        n = self.count(msg.frame_id)
        if not n:
            return None
        t, data = self.get(msg.frame_id, n - 1)
        if len(data[0]) != msg.length:
            t, data = self._sized(msg)
            if not data:
                return None
        return _decode(msg, t[-1], data[-1])

    def series(self, msg: Message, signal: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t, values)`` of ``msg.signal`` in every frame so far (choices as numbers)."""
        t, data = self._sized(msg)
        return np.asarray(t, dtype=float), signal_column(msg, signal, data)

    def decoded(self, msg: Message) -> list[Frame]:
        """Every ``msg`` frame so far, decoded."""
        t, data = self._sized(msg)
        return [_decode(msg, ti, di) for ti, di in zip(t, data)]


def _passes(sig: Signal, value: float | str, want: Any) -> bool:
    if callable(want):
        return bool(want(value))
    if isinstance(want, str):
        return value == want
    if isinstance(value, str):  # a named value, compared by its number
        value = next(int(k) for k, v in (sig.choices or {}).items() if str(v) == value)
    if sig.is_float:
        return math.isclose(value, want, rel_tol=1e-6, abs_tol=1e-12)
    return abs(value - want) <= abs(float(sig.scale)) / 2


def _describe(want: Any) -> str:
    if callable(want):
        return f"passing {getattr(want, '__name__', 'the check')}"
    return f"= {want!r}"


class Expectation:
    """A ``msg`` frame with these signal values (numbers, choice names or functions of the
    value), among the frames ``log`` gets from now on; the names are checked against the
    DBC here (``where`` names the caller in the error)."""

    def __init__(
        self,
        log: FrameLog,
        msg: Message,
        signals: dict[str, float | str | Callable[[Any], bool]],
        where: str,
    ) -> None:
        self.checks: list[tuple[Signal, Any]] = []
        for name, want in signals.items():
            sig = signal_named(msg, name, where)
            if isinstance(want, str):
                _raw_choice(msg, sig, want, where)  # a name the DBC has
            self.checks.append((sig, want))
        self._log = log
        self._msg = msg
        self._seen = log.count(msg.frame_id)  # the frames looked at so far
        self.last: Frame | None = None  #: the last frame looked at

    def poll(self) -> Frame | None:
        """The first new frame that passes the checks, or None."""
        msg = self._msg
        t, data = self._log.get(msg.frame_id, self._seen)  # only the new ones: no copy of all
        for i in range(len(t)):
            if len(data[i]) != msg.length:
                continue  # not this message: another node's frame of the wrong length
            self.last = frame = _decode(msg, t[i], data[i])
            if all(_passes(sig, frame[sig.name], want) for sig, want in self.checks):
                self._seen += i + 1
                return frame
        self._seen += len(t)
        return None

    def failure(self, where: str, start: float, end: float) -> AssertionError:
        """The error of waiting from ``start`` to ``end`` (s) in vain: what came last."""
        msg, checks, last = self._msg, self.checks, self.last
        want_text = ", ".join(f"{s.name} {_describe(w)}" for s, w in checks) or "any signals"
        if last is None:
            seen_text = f"no {msg.name} frame came at all"
        else:
            shown = {s.name: last[s.name] for s, _ in checks} or last.signals
            seen_text = f"the last {msg.name} frame, at t = {last.t:.6g} s, had " + ", ".join(
                f"{k} = {v!r}" for k, v in shown.items()
            )
        return AssertionError(
            f"{where}: no {msg.name} frame with {want_text} from t = "
            f"{start:.6g} s to {end:.6g} s: {seen_text}"
        )


def encode_frame(
    codec: pump_dbc.FrameCodec, signals: dict[str, float | str], where: str
) -> can.Message:
    """A ``codec.message`` frame: signals by name (choices by name or number), the rest 0 (or
    the nearest value of their DBC range), with the E2E counter and CRC where the message
    has them (the codec's own alive counter)."""
    msg = codec.message
    values: dict[str, float] = {}
    for sig in msg.signals:
        if sig.name in codec.managed:
            continue
        low, high = codec.limits[sig.name]
        values[sig.name] = min(max(0.0, low), high)
    for name, value in signals.items():
        sig = signal_named(msg, name, where)
        if name in codec.managed:
            raise ConfigError(f"{where}: {msg.name}.{name} is set by the E2E/SecOC codec")
        values[name] = _raw_choice(msg, sig, value, where) if isinstance(value, str) else value
    try:
        data = codec.encode(values)
    except EncodeError as err:  # a value outside the DBC range
        raise ConfigError(f"{where}: {err}") from None
    return codec.frame(data)
