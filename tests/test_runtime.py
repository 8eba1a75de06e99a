"""The virtual-time runtime and the lean python-can bus it uses."""

from __future__ import annotations

import can
import pytest

from hilbench.errors import RuntimeFault
from hilbench.runtime import VirtualRuntime


def test_lean_bus_is_a_python_can_bus():
    """Loaded by python-can through its interface entry point, with BusABC semantics."""
    with (
        can.Bus(interface="hilbench", channel="t1") as a,
        can.Bus(interface="hilbench", channel="t1") as b,
        can.Bus(
            interface="hilbench", channel="t1", can_filters=[{"can_id": 0x100, "can_mask": 0x7FF}]
        ) as c,
        can.Bus(interface="hilbench", channel="other") as d,
    ):
        assert isinstance(a, can.BusABC)
        m1 = can.Message(arbitration_id=0x100, data=b"\x01", is_extended_id=False, timestamp=1.5)
        m2 = can.Message(arbitration_id=0x200, data=b"\x02", is_extended_id=False, timestamp=2.5)
        a.send(m1)
        a.send(m2)
        assert a.recv(0) is None  # not its own frames
        got = [b.recv(0), b.recv(0), b.recv(0)]
        assert got[0].arbitration_id == 0x100 and got[0].timestamp == 1.5  # simulated time kept
        assert got[1].arbitration_id == 0x200 and got[2] is None
        assert c.recv(0).arbitration_id == 0x100 and c.recv(0) is None  # filtered
        assert d.recv(0) is None  # another channel
        with pytest.raises(can.CanOperationError):
            b.recv()  # a blocking recv in virtual time could only hang
    with pytest.raises(can.CanOperationError):
        a.send(m1)  # shut down


def test_receive_own_messages():
    with can.Bus(interface="hilbench", channel="t2", receive_own_messages=True) as a:
        a.send(can.Message(arbitration_id=1, is_extended_id=False))
        assert a.recv(0).arbitration_id == 1


class _Ticker:
    """A test node (a fake, for testing the runtime, not the bench): sends its id each tick."""

    def __init__(self, name, period, frame_id, log):
        self.name, self.period, self.frame_id, self.log = name, period, frame_id, log
        self.k = 0

    def next_deadline(self):
        return self.k * self.period

    def step(self, now, inbox):
        self.log.append((now, self.name, [m.arbitration_id for m in inbox]))
        self.k += 1
        return [can.Message(arbitration_id=self.frame_id, is_extended_id=False, timestamp=now)]


def _open(channel):
    return lambda: can.Bus(interface="hilbench", channel=channel)


def test_order_at_one_instant_and_delivery():
    """Nodes due at the same instant run in the given order and see earlier nodes' frames."""
    log = []
    a = _Ticker("a", 0.5, 0xA, log)
    b = _Ticker("b", 1.0, 0xB, log)
    with VirtualRuntime([a, b], _open("t3")) as rt:
        stats = rt.run(1.0)
    assert log == [
        (0.0, "a", []),
        (0.0, "b", [0xA]),
        (0.5, "a", [0xB]),
        (1.0, "a", []),
        (1.0, "b", [0xA, 0xA]),
    ]
    assert stats.events == 3 and stats.steps == 5 and stats.frames_sent == 5


def test_listeners_see_every_frame_in_order():
    seen = []

    class Tap(can.Listener):
        def on_message_received(self, msg):
            seen.append((msg.timestamp, msg.arbitration_id))

    with VirtualRuntime(
        [_Ticker("a", 0.25, 1, []), _Ticker("b", 0.5, 2, [])], _open("t4"), [Tap()]
    ) as rt:
        rt.run(0.5)
    assert seen == [(0.0, 1), (0.0, 2), (0.25, 1), (0.5, 1), (0.5, 2)]


def test_a_node_that_does_not_advance_is_a_fault():
    class Stuck(_Ticker):
        def step(self, now, inbox):
            return []

    with (
        VirtualRuntime([Stuck("stuck", 1.0, 1, [])], _open("t5")) as rt,
        pytest.raises(RuntimeFault, match="stuck"),
    ):
        rt.run(1.0)


def test_closes_buses_even_when_opening_fails():
    opened = []

    def flaky():
        if len(opened) == 2:
            raise can.CanInterfaceNotImplementedError("no more")
        bus = can.Bus(interface="hilbench", channel="t6")
        opened.append(bus)
        return bus

    with pytest.raises(can.CanInterfaceNotImplementedError):
        VirtualRuntime([_Ticker("a", 1, 1, []), _Ticker("b", 1, 2, [])], flaky)
    assert all(bus._is_shutdown for bus in opened)
