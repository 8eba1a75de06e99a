"""AUTOSAR E2E profile 2 helpers of pump_dbc, against AUTOSAR's published CRC8H2F check
values, cantools.autosar.compute_profile2_crc and hand decoding of the DBC layout."""

import math
import re

import cantools.autosar
import pytest
from cantools.database.errors import EncodeError
from hypothesis import given, settings
from hypothesis import strategies as st

import pump_dbc
from pump_dbc import E2EReceiver, E2EStatus, FrameCodec

# AUTOSAR SWS CRC Library, CRC8H2F (poly 0x2F, init 0xFF, xor-out 0xFF) check table,
# plus the usual "123456789" check value.
CRC8H2F_VECTORS = [
    (bytes.fromhex("00000000"), 0x12),
    (bytes.fromhex("F20183"), 0xC2),
    (bytes.fromhex("0FAA0055"), 0xC6),
    (bytes.fromhex("00FF5511"), 0x77),
    (bytes.fromhex("332255AABBCCDDEEFF"), 0x11),
    (bytes.fromhex("926B55"), 0x33),
    (bytes.fromhex("FFFFFFFF"), 0x6C),
    (b"123456789", 0xDF),
]


@pytest.fixture(scope="module")
def db():
    return pump_dbc.load()


def dbc_data_id(frame_id):
    """The E2EDataID attribute of a frame, read from the DBC text itself."""
    text = pump_dbc.DBC_PATH.read_text()
    m = re.search(rf'^BA_ "E2EDataID" BO_ {frame_id} (\d+);', text, re.MULTILINE)
    assert m, f"no E2EDataID for {frame_id} in the DBC"
    return int(m.group(1))


@pytest.mark.parametrize(
    ("data", "crc"), CRC8H2F_VECTORS, ids=[d.hex() for d, _ in CRC8H2F_VECTORS]
)
def test_crc8h2f_autosar_vectors(data, crc):
    """crc8h2f equals AUTOSAR's published CRC8H2F check values."""
    assert pump_dbc.crc8h2f(data) == crc
    assert pump_dbc.crc8h2f(bytearray(data)) == crc


def test_crc8h2f_empty():
    """No data: init 0xFF xor-out 0xFF = 0x00."""
    assert pump_dbc.crc8h2f(b"") == 0x00


@settings(derandomize=True, max_examples=300, deadline=None, database=None)
@given(raw=st.binary(min_size=2, max_size=8), data_id=st.integers(0, 255))
def test_profile2_crc_matches_cantools(raw, data_id):
    """profile2_crc(raw, id) == cantools.autosar.compute_profile2_crc(raw, id)."""
    assert pump_dbc.profile2_crc(raw, data_id) == cantools.autosar.compute_profile2_crc(
        raw, data_id
    )


@pytest.mark.parametrize(
    ("raw", "data_id"),
    [
        (bytes(8), 0),
        (bytes(8), 17),
        (bytes.fromhex("00 05 20 A1 07 00 00 00"), 16),
        (bytes.fromhex("FF FF FF FF FF FF FF FF"), 255),
        (bytes.fromhex("AB 0F"), 18),
    ],
)
def test_profile2_crc_fixed_list(raw, data_id):
    """Fixed payloads: profile2_crc equals cantools, and ignores byte 0 (the CRC slot)."""
    expected = cantools.autosar.compute_profile2_crc(raw, data_id)
    assert pump_dbc.profile2_crc(raw, data_id) == expected
    assert pump_dbc.profile2_crc(bytes([raw[0] ^ 0xFF]) + raw[1:], data_id) == expected


def test_tank_level_frame_layout_crc_and_counter(db):
    """17 TankLevel frames: byte 0 = CRC(bytes 1..7 + DataID), counter 0..15 then 0, level 0.5."""
    data_id = dbc_data_id(0x110)
    assert data_id == 17
    codec = FrameCodec(db, "TankLevel")
    frames = [codec.encode({"Level": 0.5}) for _ in range(17)]
    for k, raw in enumerate(frames):
        assert len(raw) == 8
        assert raw[0] == cantools.autosar.compute_profile2_crc(raw, data_id)
        assert raw[0] == pump_dbc.crc8h2f(raw[1:8] + bytes([data_id]))
        assert raw[1] & 0x0F == k % 16  # 0, 1, ..., 15, 0
        assert raw[1] >> 4 == 0
        # Level: bit 16, 32 bit signed little endian, scale 1e-6: 0.5 m -> 500000
        assert int.from_bytes(raw[2:6], "little", signed=True) == 500_000
        assert raw[6:] == b"\x00\x00"
        assert codec.decode(raw)["Level"] == pytest.approx(0.5, abs=1e-6)
    assert frames[16] == frames[0]


def test_encode_sets_counter_and_crc_in_values(db):
    """encode() writes Counter and Crc into the given dict (documented in-place update)."""
    codec = FrameCodec(db, "TankLevel")
    values = {"Level": -1.25}
    raw = codec.encode(values)
    assert values["Counter"] == 0
    assert int.from_bytes(raw[2:6], "little", signed=True) == -1_250_000
    assert codec.decode(raw)["Level"] == pytest.approx(-1.25, abs=1e-6)


@pytest.mark.parametrize("value", [3000.0, -3000.0, 2000.001, math.nan, math.inf])
def test_encode_out_of_range_raises(db, value):
    """Outside the DBC range [-2000, 2000] m, or NaN/inf: cantools EncodeError."""
    codec = FrameCodec(db, "TankLevel")
    with pytest.raises(EncodeError):
        codec.encode({"Level": value})


def test_encode_range_ends_accepted_and_failed_encode_keeps_counter(db):
    """+-2000 m encode (2e9 raw fits int32); a failed encode does not use up a counter value."""
    codec = FrameCodec(db, "TankLevel")
    a = codec.encode({"Level": 2000.0})
    with pytest.raises(EncodeError):
        codec.encode({"Level": 3000.0})
    b = codec.encode({"Level": -2000.0})
    assert int.from_bytes(a[2:6], "little", signed=True) == 2_000_000_000
    assert int.from_bytes(b[2:6], "little", signed=True) == -2_000_000_000
    assert (a[1] & 0x0F, b[1] & 0x0F) == (0, 1)


def test_clip(db):
    """clip() limits to the DBC range [-2000, 2000] and flags it; NaN passes through unflagged."""
    codec = FrameCodec(db, "TankLevel")
    assert codec.clip("Level", 3000.0) == (2000.0, True)
    assert codec.clip("Level", -3000.0) == (-2000.0, True)
    assert codec.clip("Level", 0.5) == (0.5, False)
    assert codec.clip("Level", 2000.0) == (2000.0, False)
    value, clipped = codec.clip("Level", math.nan)
    assert math.isnan(value) and clipped is False
    speed = FrameCodec(db, "PumpSpeed")
    assert speed.clip("Speed", 1e6) == (20000.0, True)


def test_receiver_statuses(db):
    """INITIAL, OK, REPEATED (counter kept), OK after the repeat, OK_SOME_LOST, WRONG_CRC,
    WRONG_LENGTH, and the 15 -> 0 wrap is OK."""
    tx = FrameCodec(db, "TankLevel")
    frames = [tx.encode({"Level": 0.1 * k}) for k in range(20)]  # counters 0..15, 0..3
    rx = E2EReceiver(FrameCodec(db, "TankLevel"))

    assert rx.check(frames[0]) is E2EStatus.INITIAL
    assert rx.check(frames[1]) is E2EStatus.OK
    assert rx.check(frames[1]) is E2EStatus.REPEATED
    assert rx.last_counter == 1
    assert rx.check(frames[2]) is E2EStatus.OK  # counter not advanced by the repeat
    assert rx.check(frames[4]) is E2EStatus.OK_SOME_LOST  # frame 3 lost
    assert rx.last_counter == 4

    bad = bytearray(frames[5])
    bad[3] ^= 0x08  # one data bit
    assert rx.check(bad) is E2EStatus.WRONG_CRC
    assert rx.check(frames[5][:7]) is E2EStatus.WRONG_LENGTH
    assert rx.check(frames[5] + b"\x00") is E2EStatus.WRONG_LENGTH
    assert rx.last_counter == 4  # rejected frames leave the counter alone
    assert rx.check(frames[5]) is E2EStatus.OK

    for k in range(6, 17):  # ... 15 -> 0
        assert rx.check(frames[k]) is E2EStatus.OK
    assert rx.last_counter == 0


def test_receiver_wrong_data_id(db):
    """A frame protected with another DataID (MotorVoltage, 16) fails TankLevel's CRC check."""
    assert dbc_data_id(0x100) != dbc_data_id(0x110)
    raw = bytearray(FrameCodec(db, "TankLevel").encode({"Level": 0.5}))
    raw[0] = cantools.autosar.compute_profile2_crc(raw, dbc_data_id(0x100))
    assert E2EReceiver(FrameCodec(db, "TankLevel")).check(raw) is E2EStatus.WRONG_CRC


def test_codec_reads_data_id_from_dbc(db):
    """FrameCodec.data_id equals the E2EDataID attribute in the DBC text for each frame."""
    for name, frame_id in [("MotorVoltage", 0x100), ("TankLevel", 0x110), ("PumpSpeed", 0x120)]:
        codec = FrameCodec(db, name)
        assert codec.frame_id == frame_id
        assert codec.protected
        assert codec.data_id == dbc_data_id(frame_id)


@pytest.mark.parametrize(
    ("status", "accepted"),
    [
        (E2EStatus.OK, True),
        (E2EStatus.INITIAL, True),
        (E2EStatus.OK_SOME_LOST, True),
        (E2EStatus.REPEATED, False),
        (E2EStatus.WRONG_CRC, False),
        (E2EStatus.WRONG_LENGTH, False),
    ],
)
def test_status_accepted(status, accepted):
    """Fresh data (OK, INITIAL, OK_SOME_LOST) is accepted; stale or corrupt data is not."""
    assert status.accepted is accepted
