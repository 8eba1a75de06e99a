"""hilbench.columns.signal_column against cantools' own decoder, on random payloads."""

from __future__ import annotations

import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import DBC
from hilbench.columns import packed_signal_column, signal_column

DB = cantools.database.load_file(str(DBC), strict=True)
SIGNALS = [(m.name, s.name) for m in DB.messages for s in m.signals]


@pytest.mark.parametrize("message,signal", SIGNALS, ids=[f"{m}.{s}" for m, s in SIGNALS])
@settings(max_examples=25, derandomize=True, deadline=None)
@given(payloads=st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=20))
def test_equals_cantools_decode(message, signal, payloads):
    m = DB.get_message_by_name(message)
    ours = signal_column(m, signal, payloads)
    theirs = np.array([m.decode(p, decode_choices=False)[signal] for p in payloads], dtype=float)
    np.testing.assert_array_equal(ours, theirs)  # bit for bit, NaN where a float is NaN


def test_empty_and_short_payloads():
    m = DB.get_message_by_name("TankLevel")
    assert signal_column(m, "Level", []).size == 0
    with pytest.raises(cantools.database.DecodeError):
        signal_column(m, "Level", [b"\x00" * 8, b"\x00"])  # the slow path reports it


@pytest.mark.parametrize("message,signal", SIGNALS, ids=[f"{m}.{s}" for m, s in SIGNALS])
@settings(max_examples=10, derandomize=True, deadline=None)
@given(payloads=st.lists(st.binary(min_size=8, max_size=8), min_size=0, max_size=20))
def test_packed_payloads_equal_cantools_decode(message, signal, payloads):
    """What a recorder keeps of a long run: the payloads end to end in one buffer."""
    m = DB.get_message_by_name(message)
    ours = packed_signal_column(m, signal, bytearray(b"".join(payloads)))
    theirs = np.array([m.decode(p, decode_choices=False)[signal] for p in payloads], dtype=float)
    np.testing.assert_array_equal(ours, theirs)


def test_packed_payloads_must_be_whole():
    m = DB.get_message_by_name("TankLevel")
    with pytest.raises(ValueError, match="not whole TankLevel payloads of 8"):
        packed_signal_column(m, "Level", b"\x00" * 12)
