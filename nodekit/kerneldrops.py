"""Frames the kernel dropped in front of a SocketCAN socket, and its receive buffer.

When a reader falls behind, the kernel queues received frames on its socket up to the
socket's receive buffer (``SO_RCVBUF``) and then drops them, counting each in the
socket's ``sk_drops``. Linux reports that count two ways:

- ``SO_RXQ_OVFL``: set on the socket, every ``recvmsg`` after the first drop carries the
  count as ancillary data. python-can's socketcan bus asks for one ancillary item (the
  ``SO_TIMESTAMPNS`` stamp) and asserts it got exactly one, so setting this option on its
  socket would break its receive path at the first drop;
- ``SO_MEMINFO`` (Linux 4.12+): ``getsockopt`` returns the socket's memory counters, of
  which ``SK_MEMINFO_DROPS`` is the same ``sk_drops``. Read whenever asked, nothing on the
  receive path changes.

So the bench reads ``SO_MEMINFO`` from the bus's own socket (``SocketcanBus.socket``);
``tests/test_back2back.py`` checks, in the VM, that it equals what ``SO_RXQ_OVFL`` reports
on the same socket, and that frames sent = frames received + dropped. Other interfaces
(``virtual``, ``remote``, ...) do not say: ``kernel_drops`` is ``None`` there, and the
E2E alive-counter gaps in what was received are the measure of loss instead.
"""

from __future__ import annotations

import socket
import struct
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import can

__all__ = ["SO_MEMINFO", "SO_RXQ_OVFL", "kernel_drops", "set_receive_buffer"]

#: ``<asm-generic/socket.h>``; Python's ``socket`` module does not name them.
SO_RXQ_OVFL = 40
SO_MEMINFO = 55
_SK_MEMINFO_DROPS = 8  # index in the u32 array (``<linux/sock_diag.h>``)
_SK_MEMINFO_VARS = 9


def _can_socket(bus: Any) -> socket.socket | None:
    sock = getattr(bus, "socket", None)
    af_can = getattr(socket, "AF_CAN", None)
    if isinstance(sock, socket.socket) and af_can is not None and sock.family == af_can:
        return sock
    return None


def kernel_drops(bus: can.BusABC) -> int | None:
    """Frames the kernel dropped because ``bus``'s socket was full, since it was opened;
    ``None`` where the interface does not tell (not SocketCAN, or a kernel without
    ``SO_MEMINFO``, or the socket already closed)."""
    sock = _can_socket(bus)
    if sock is None or sock.fileno() < 0:
        return None
    try:
        raw = sock.getsockopt(socket.SOL_SOCKET, SO_MEMINFO, 4 * _SK_MEMINFO_VARS)
    except OSError:
        return None
    if len(raw) < 4 * (_SK_MEMINFO_DROPS + 1):
        return None
    return int(struct.unpack_from("I", raw, 4 * _SK_MEMINFO_DROPS)[0])


def set_receive_buffer(bus: can.BusABC, size: int) -> int:
    """Ask for a receive buffer of ``size`` bytes on ``bus``'s SocketCAN socket; the size
    the kernel set (it doubles the request, within its limits). ``ValueError`` if ``bus``
    is not SocketCAN."""
    sock = _can_socket(bus)
    if sock is None:
        raise ValueError("rcvbuf applies to socketcan buses only")
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
    return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
