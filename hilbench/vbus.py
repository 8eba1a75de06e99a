"""A lean python-can bus for virtual time: ``can.Bus(interface="hilbench", channel=...)``.

python-can's own ``virtual`` interface is built for threads in real time: every send deep-copies
the message once per receiver and goes through a locked ``queue.Queue``. In virtual time one
thread steps every node in turn, so this bus hands each receiver the same ``can.Message``
through a plain deque. The price is a contract: receivers must not modify received messages
(no node does). Timestamps are kept as the sender set them: they are simulated time.

It is registered as a python-can interface plugin (entry point group ``can.interface``), so
it is a real ``can.BusABC``: ``recv``, filters, ``send``, ``shutdown`` and the context manager
work as on any other interface. ``tools/benchmark.py`` measures both interfaces side by side.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import can

__all__ = ["VirtualTimeBus"]

# channel name -> the buses open on it
_channels: dict[str, list[VirtualTimeBus]] = {}


class VirtualTimeBus(can.BusABC):
    """Buses on the same channel (in one process) see each other's frames at once."""

    def __init__(
        self,
        channel: Any = "vcan0",
        receive_own_messages: bool = False,
        **kwargs: Any,
    ) -> None:
        super().__init__(channel=channel, **kwargs)
        self.channel = str(channel)
        self.channel_info = f"hilbench virtual-time bus {self.channel}"
        self.receive_own_messages = receive_own_messages
        self._queue: deque[can.Message] = deque()
        self._peers = _channels.setdefault(self.channel, [])
        self._peers.append(self)
        self._open = True

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        for peer in self._peers:
            if peer is not self or self.receive_own_messages:
                peer._queue.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self._open:
            raise can.CanOperationError(f"{self.channel_info} is shut down")
        # Virtual time never waits: an empty queue means nothing has been sent yet.
        if self._queue:
            return self._queue.popleft(), False
        if timeout is None:
            # Nobody else can run while we wait, so a blocking recv would hang for ever.
            raise can.CanOperationError(
                f"{self.channel_info}: recv() without a timeout on an empty virtual-time bus"
            )
        return None, False

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """``BusABC.recv`` without its clock reads: virtual time never waits.

        Filters apply as on any bus. An empty bus returns ``None`` at once for any timeout
        but ``None``, which raises (a blocking recv could only hang).
        """
        queue = self._queue
        while queue:
            msg = queue.popleft()
            if self._filters is None or self._matches_filters(msg):
                return msg
        nothing, _ = self._recv_internal(timeout)  # None, or raises for a blocking call
        return nothing

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            self._peers.remove(self)
            if not self._peers:
                _channels.pop(self.channel, None)
        super().shutdown()
