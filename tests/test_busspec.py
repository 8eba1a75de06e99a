"""nodekit's bus-spec grammar: INTERFACE[:CHANNEL][,KEY=VALUE...]."""

from __future__ import annotations

import can
import pytest

from nodekit import BusSpec, open_bus, parse_bus_spec

GOOD = [
    ("virtual", BusSpec("virtual", "vcan0", {})),
    ("virtual:bench1", BusSpec("virtual", "bench1", {})),
    ("socketcan:vcan0", BusSpec("socketcan", "vcan0", {})),
    (" socketcan:vcan1 ", BusSpec("socketcan", "vcan1", {})),
    ("pcan:PCAN_USBBUS1,bitrate=500000", BusSpec("pcan", "PCAN_USBBUS1", {"bitrate": 500000})),
    (
        "kvaser:0,bitrate=250000,fd=true,data-bitrate=2000000",
        BusSpec("kvaser", "0", {"bitrate": 250000, "fd": True, "data_bitrate": 2000000}),
    ),
    (
        "virtual:x,receive_own_messages=false",
        BusSpec("virtual", "x", {"receive_own_messages": False}),
    ),
    ("hilbench", BusSpec("hilbench", "vcan0", {})),
]


@pytest.mark.parametrize("text,spec", GOOD, ids=[g[0].strip() for g in GOOD])
def test_parses(text, spec):
    assert parse_bus_spec(text) == spec
    assert parse_bus_spec(str(spec)) == spec  # str() gives a spec back


# (text, what the message must say)
BAD = [
    ("", "empty"),
    ("kvasr:0", "unknown interface 'kvasr'"),
    ("remote", "remote needs a channel"),
    ("socketcan", "socketcan needs a channel"),
    ("socketcan:", "socketcan needs a channel"),
    ("socketcan:vcan0,bitrate", "'bitrate' is not KEY=VALUE"),
    ("socketcan:vcan0,=5", "is not KEY=VALUE"),
    ("virtual:x,channel=y", "before the first ','"),
]


@pytest.mark.parametrize("text,says", BAD, ids=[b[0] or "empty" for b in BAD])
def test_bad_specs_name_the_problem(text, says):
    with pytest.raises(ValueError) as err:
        parse_bus_spec(text)
    message = str(err.value)
    assert says in message and "\n" not in message
    if text:
        assert repr(text) in message


def test_opens_a_real_python_can_bus_and_carries_a_frame():
    with open_bus("virtual:spec-test") as a, open_bus(parse_bus_spec("virtual:spec-test")) as b:
        assert isinstance(a, can.BusABC)
        a.send(can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and msg.arbitration_id == 0x123 and bytes(msg.data) == b"\x01\x02"


def test_a_bus_that_cannot_open_says_which_and_why():
    """No such interface on any machine: python-can's own error class, one line, the spec."""
    with pytest.raises(can.CanInitializationError) as err:
        open_bus("socketcan:hb-nonexistent")
    message = str(err.value)
    assert message.startswith("cannot open bus socketcan:hb-nonexistent: ")
    assert "\n" not in message and len(message) > len("cannot open bus socketcan:hb-nonexistent: ")


def test_missing_plugin_names_the_package_to_install(monkeypatch):
    """Where python-can-remote is not installed, python-can does not know "remote"."""
    monkeypatch.setattr(
        can.interfaces, "VALID_INTERFACES", frozenset(can.interfaces.VALID_INTERFACES) - {"remote"}
    )
    with pytest.raises(ValueError, match="install python-can-remote"):
        parse_bus_spec("remote:ws://127.0.0.1:54701")


def test_remote_spec_keeps_the_url_whole():
    spec = parse_bus_spec("remote:ws://127.0.0.1:54701/")
    assert (spec.interface, spec.channel) == ("remote", "ws://127.0.0.1:54701/")
