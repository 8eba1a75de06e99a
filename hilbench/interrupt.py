"""Ctrl-C and SIGTERM, stopping a virtual-time run at a clean point.

A signal's default Python behaviour raises ``KeyboardInterrupt`` wherever the main thread
happens to be, and SIGTERM's default kills the process outright (a buffered log loses its
tail, the last line may be cut). Here both stop a run the same way:

- ``handling_signals()`` (the CLI, around a command): SIGINT raises ``KeyboardInterrupt``,
  SIGTERM raises ``Terminated`` (a ``KeyboardInterrupt``, so every ``except`` and
  ``finally`` written for Ctrl-C serves it too; the CLI exits 130 or 143);
- ``deferred()`` (``hilbench.scenario.run_scenario``, around the runtime): while it is
  active a signal only records the request; ``checkpoint()``, which the virtual-time
  runtime calls at the start of every instant, before any node steps, raises it there. An
  interrupted run then stops between two instants: never in the middle of handing a frame
  to the log (a frame taken off the bus but not yet written would be lost), and the log
  ends with the last instant complete.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

__all__ = ["Terminated", "checkpoint", "deferred", "forget", "handling_signals", "request"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, handled as Ctrl-C is (exit status 143 rather than 130)."""


_deferring = 0
_pending: type[KeyboardInterrupt] | None = None


def request(exc: type[KeyboardInterrupt]) -> None:
    """Stop what runs in the main thread: at the next ``checkpoint`` inside ``deferred``,
    else at once (``exc`` is raised here)."""
    global _pending
    if _deferring:
        _pending = exc
        return
    raise exc()


def checkpoint() -> None:
    """Raise the interruption requested while ``deferred`` was active, if any."""
    global _pending
    if _pending is not None:
        exc, _pending = _pending, None
        raise exc()


def forget() -> None:
    """Drop the interruption requested and not yet raised, if any (a pool's worker whose
    run ended before the request reached a ``checkpoint``: there is nothing left to stop)."""
    global _pending
    _pending = None


@contextmanager
def deferred() -> Iterator[None]:
    """Signals inside the block wait for a ``checkpoint`` (one left pending at its end is
    raised then)."""
    global _deferring
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
    if not _deferring:
        checkpoint()


def _on_signal(signum: int, frame: FrameType | None) -> None:
    request(Terminated if signum == signal.SIGTERM else KeyboardInterrupt)


@contextmanager
def handling_signals() -> Iterator[None]:
    """SIGINT and SIGTERM through ``request`` for the block (main thread only; elsewhere,
    and for the parts of a command outside ``deferred``, they interrupt at once)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
