"""Decoding one signal from many frames at once (for series the harness records).

cantools decodes a frame at a time (about 1.5 us each here); the harness wants one signal
from every level frame of a run, which numpy can do for all of them in one pass. The fast
path covers what the bench's DBCs use for such series, little-endian integer signals in
frames of up to 8 bytes; anything else goes through cantools frame by frame. The tests
check both paths against ``cantools`` ``Message.decode`` on random payloads.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import cast

import numpy as np
from cantools.database.can import Message

__all__ = ["packed_signal_column", "signal_column"]


def signal_column(message: Message, signal: str, payloads: Sequence[bytes]) -> np.ndarray:
    """Physical values of ``signal`` in each payload (all of ``message``'s length)."""
    if len(payloads) == 0:
        return np.empty(0)
    if not all(len(p) == message.length for p in payloads):
        return _decoded(message, signal, payloads)  # cantools names what is wrong
    return packed_signal_column(message, signal, b"".join(payloads))


def packed_signal_column(
    message: Message, signal: str, packed: bytes | bytearray | memoryview
) -> np.ndarray:
    """``signal_column`` of payloads stored end to end, each ``message.length`` bytes (how
    a recorder keeps a long run's level frames without an object per frame)."""
    sig = message.get_signal_by_name(signal)
    size = message.length
    if size == 0 or len(packed) % size:
        raise ValueError(f"{len(packed)} bytes are not whole {message.name} payloads of {size}")
    n = len(packed) // size
    if n == 0:
        return np.empty(0)
    fast = sig.byte_order == "little_endian" and not sig.is_float and size <= 8
    if not fast:
        view = memoryview(packed)
        return _decoded(
            message, signal, [bytes(view[k : k + size]) for k in range(0, n * size, size)]
        )
    raw8 = np.zeros((n, 8), dtype=np.uint8)
    raw8[:, :size] = np.frombuffer(packed, dtype=np.uint8).reshape(n, size)
    words = raw8.view("<u8")[:, 0]
    values = (words >> np.uint64(sig.start)) & np.uint64((1 << sig.length) - 1)
    ints = values.astype(np.int64)
    if sig.is_signed:
        ints = np.where(ints >= 1 << (sig.length - 1), ints - (1 << sig.length), ints)
    # The same float operations as cantools' LinearConversion: raw * scale + offset.
    return ints * float(sig.scale) + float(sig.offset)


def _decoded(message: Message, signal: str, payloads: Sequence[bytes]) -> np.ndarray:
    """The slow path: cantools frame by frame."""
    decoded = (cast(dict, message.decode(p, decode_choices=False)) for p in payloads)
    return np.array([values[signal] for values in decoded], dtype=float)
