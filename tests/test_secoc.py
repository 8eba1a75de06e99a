"""SecOC on the ECU's commands (pump_dbc.secoc, the ECU's receive path, the keys).

Oracles independent of the code under test: the AES-CMAC test vectors of NIST SP 800-38B /
RFC 4493; cantools' own SecOC helper (``cantools.autosar.secoc.apply_authenticator``) for
the frame layout; cantools' decoding of the DBC for the signals; frames the tests build
themselves with cantools and ``cryptography`` (``conftest.sender_frame``).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import can
import cantools
import pytest
from cantools.autosar.secoc import apply_authenticator, compute_authenticator
from cantools.database.can.formats.arxml.message_specifics import AutosarMessageSpecifics
from cantools.database.can.formats.arxml.secoc_properties import AutosarSecOCProperties
from hypothesis import given, settings
from hypothesis import strategies as st

import pump_dbc
from conftest import BENCH_KEY, DBC, Commander, oracle_cmac, sender_frame
from firmware_sim import EcuConfig, EcuState, Mode, MonitorConfig, PumpEcu
from hilbench.errors import ConfigError
from hilbench.scenario import Scenario, bench_key, build_nodes, run_scenario
from pump_dbc import secoc

DB = cantools.database.load_file(str(DBC), strict=True)
SETPOINT = DB.get_message_by_name("LevelSetpoint")

# RFC 4493 section 4 (the NIST SP 800-38B AES-128 examples).
RFC4493_KEY = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
RFC4493_MESSAGE = bytes.fromhex(
    "6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e51"
    "30c81c46a35ce411e5fbc1191a0a52eff69f2445df4f9b17ad2b417be66c3710"
)
RFC4493 = [
    (0, "bb1d6929e95937287fa37d129b756746"),
    (16, "070a16b46b4d4144f79bdd9dd04a287c"),
    (40, "dfa66747de9ae63030ca32611497c827"),
    (64, "51f0bebf7e3b9d92fc49741779363cfe"),
]


@pytest.mark.parametrize(("length", "mac"), RFC4493)
def test_the_cmac_is_rfc_4493s(length, mac):
    data = RFC4493_MESSAGE[:length]
    assert secoc.aes_cmac(RFC4493_KEY, data).hex() == mac
    assert oracle_cmac(RFC4493_KEY, data).hex() == mac  # the tests' own signer too


def test_the_virtual_time_key_is_the_documented_one():
    """The public key of virtual time is the one the tests derive themselves (conftest)."""
    assert secoc.VIRTUAL_TIME_KEY == BENCH_KEY


def _cantools_secured_message():
    """LevelSetpoint with the SecOC properties an ARXML would give cantools: our layout."""
    db = cantools.database.load_file(str(DBC), strict=True)
    m = db.get_message_by_name("LevelSetpoint")
    specifics = AutosarMessageSpecifics()
    specifics._secoc = AutosarSecOCProperties(
        auth_algorithm_name="AES-CMAC-128",
        freshness_algorithm_name="counter",
        payload_length=4,
        data_id=512,
        auth_tx_bit_length=24,
        freshness_bit_length=32,
        freshness_tx_bit_length=8,
    )
    m.autosar = specifics
    return m


@pytest.mark.parametrize("freshness", [1, 2, 255, 256, 257, 70_000, 2**32 - 1])
def test_the_frame_is_cantools_secoc_layout(freshness):
    """cantools' apply_authenticator, given the authentic PDU and a CMAC authenticator,
    builds the same 8 bytes the tester sends; cantools decodes them back to the values."""
    m = _cantools_secured_message()
    codec = pump_dbc.FrameCodec(pump_dbc.load(DBC), "LevelSetpoint", key=BENCH_KEY)
    codec.freshness = freshness - 1
    ours = codec.encode({"Setpoint": 0.5, "Mode": 1})

    def cmac(dbmsg, auth_data, freshness_value):
        return oracle_cmac(BENCH_KEY, auth_data)

    theirs = apply_authenticator(bytes(ours[:4]) + bytes(4), m, cmac, freshness)
    assert bytes(ours) == bytes(theirs)
    # The data cantools authenticates: data id (16 bits), the PDU, the whole freshness.
    auth = compute_authenticator(bytes(ours), m, lambda d, a, f: bytes(a), freshness)
    assert auth == b"\x02\x00" + bytes(ours[:4]) + freshness.to_bytes(4, "big")
    values = DB.decode_message(SETPOINT.frame_id, bytes(ours), decode_choices=False)
    assert values["Setpoint"] == 0.5 and values["Mode"] == 1
    assert values["Freshness"] == freshness % 256
    assert values["Mac"] == int.from_bytes(oracle_cmac(BENCH_KEY, auth)[:3], "big")
    # cantools' E2E profile 2 CRC over the authentic PDU
    from cantools.autosar import compute_profile2_crc

    assert values["Crc"] == compute_profile2_crc(bytes(ours[:4]), 32)


@pytest.mark.parametrize("setpoint", [0.0, 0.5, 1.0, 1.5, 2.0, -0.5, 10.0, 12.5])
def test_the_papers_setpoints_are_exact(setpoint):
    """0 -> 1 m and 0.5 m steps come out of the frame as the same floats."""
    frame = sender_frame("LevelSetpoint", 0.0, Setpoint=setpoint, Mode=1)
    assert DB.decode_message(SETPOINT.frame_id, frame.data)["Setpoint"] == setpoint


def test_cantools_decode_reads_every_frame_of_a_bench_log(tmp_path):
    """``python -m cantools decode`` on a run's candump log: every line decoded (no unknown
    id, no error), the commands with their Freshness and Mac."""
    scenario = Scenario(name="x").with_settings([("run.duration_s", 0.3)])
    log = run_scenario(scenario, tmp_path / "x.log").log
    lines = log.read_text().splitlines()
    out = subprocess.run(
        [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
        input="\n".join(lines) + "\n",
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    assert len(out) == len(lines)
    names = {m.name for m in DB.messages}
    decoded = [re.search(r" :: (\w+)\(", line) for line in out]
    assert all(d is not None and d.group(1) in names for d in decoded), out
    commands = [line for line in out if "LevelSetpoint(" in line]
    assert commands and all("Freshness:" in c and "Mac:" in c for c in commands)


# -- the ECU's receive path ---------------------------------------------------------------


def _ecu(**monitors):
    return PumpEcu(
        pump_dbc.load(DBC),
        EcuConfig(
            kp=1, ki=0, kd=0, period_s=0.001, phase_s=0.0, monitors=MonitorConfig(**monitors)
        ),
    )


def _status(out):
    m = DB.get_message_by_name("EcuStatus")
    return [m.decode(f.data, decode_choices=False) for f in out if f.arbitration_id == m.frame_id]


def _forged(frame, **change):
    """``frame`` with bytes changed (``{index: value}``) and its E2E CRC made right again:
    what an attacker without the key can do."""
    from cantools.autosar import compute_profile2_crc

    data = bytearray(frame.data)
    for i, v in change.items():
        data[int(i[1:])] = v
    data[0] = compute_profile2_crc(bytes(data[:4]), 32)
    return can.Message(
        timestamp=frame.timestamp,
        arbitration_id=frame.arbitration_id,
        is_extended_id=False,
        data=data,
    )


def test_a_forged_mac_is_refused_counted_and_reported():
    ecu = _ecu()
    cmd = Commander()
    ecu.step(0.0, [cmd.frame(0.0, Setpoint=0.5, Mode=1)])
    forged = sender_frame(
        "LevelSetpoint", 0.001, Setpoint=12.0, Mode=2, Counter=1, Freshness=2, Mac=0x123456
    )
    wrong_key = sender_frame(
        "LevelSetpoint", 0.001, key=bytes(16), Setpoint=12.0, Mode=2, Counter=1, Freshness=2
    )
    ecu.step(0.001, [forged, wrong_key])
    assert (ecu.setpoint_m, ecu.mode) == (0.5, Mode.AUTO)
    assert ecu.counters.rejected == {"LevelSetpoint:auth_failed": 2}
    out = []
    t = 0.002
    while not _status(out):
        out = ecu.step(t, [])
        t = ecu.next_deadline()
    status = _status(out)[0]
    assert status["FaultRxAuth"] == 1 and status["FaultRxFreshness"] == 0
    assert status["RxErrorCount"] == 2
    # The legitimate sender goes on: its next frame (counter 1, freshness 2) is taken.
    ecu.step(t, [cmd.frame(t, Setpoint=1.0, Mode=1)])
    assert ecu.setpoint_m == 1.0 and ecu.counters.accepted["LevelSetpoint"] == 2


def test_a_replay_is_refused_as_stale_and_reported():
    ecu = _ecu()
    cmd = Commander()
    first = cmd.frame(0.0, Setpoint=1.0, Mode=1)
    second = cmd.frame(0.001, Setpoint=0.5, Mode=2)
    ecu.step(0.0, [first])
    ecu.step(0.001, [second])
    ecu.step(0.002, [first, second])  # both replayed
    assert (ecu.setpoint_m, ecu.mode) == (0.5, Mode.OPEN_LOOP)
    assert ecu.counters.rejected == {"LevelSetpoint:stale_freshness": 2}
    out = ecu.step(0.01, [])
    status = _status(out)[0]
    assert status["FaultRxFreshness"] == 1 and status["FaultRxAuth"] == 0


def test_a_forged_counter_does_not_move_the_counter_on():
    """A captured frame with another counter (its CRC fixed up): refused on its MAC, and the
    legitimate sender's next counter is still the one the ECU expects (no REPEATED)."""
    ecu = _ecu()
    cmd = Commander()
    ecu.step(0.0, [cmd.frame(0.0, Setpoint=1.0, Mode=1)])
    captured = sender_frame("LevelSetpoint", 0.0, Setpoint=1.0, Mode=1, Counter=0, Freshness=1)
    forged = [_forged(captured, b1=(captured.data[1] & 0xF0) | c) for c in range(1, 16)]
    ecu.step(0.001, forged)
    assert ecu.counters.rejected == {"LevelSetpoint:auth_failed": 15}
    ecu.step(0.002, [cmd.frame(0.002, Setpoint=0.75, Mode=1)])
    assert ecu.setpoint_m == 0.75 and ecu.counters.rejected == {"LevelSetpoint:auth_failed": 15}


def test_a_forged_reset_never_clears_failsafe():
    """High-high latched FAILSAFE: forged and replayed RESETs leave it latched; the
    tester's own RESET clears it."""
    ecu = _ecu(high_high_m=0.8)
    cmd = Commander()
    level = 0
    ecu.step(0.0, [cmd.frame(0.0, Setpoint=0.0, Mode=int(Mode.RESET))])
    captured_reset = sender_frame(
        "LevelSetpoint", 0.0, Setpoint=0.0, Mode=int(Mode.RESET), Counter=0, Freshness=1
    )
    ecu.step(0.001, [sender_frame("TankLevel", 0.001, Counter=level, Level=0.9)])
    level += 1
    ecu.step(0.002, [])
    assert ecu.state is EcuState.FAILSAFE and ecu.counters.resets == 1
    attacks = [
        captured_reset,  # replayed
        _forged(captured_reset, b4=2),  # its freshness moved on, MAC kept
        sender_frame("LevelSetpoint", 0.003, Mode=3, Counter=1, Freshness=2, Mac=0),
        sender_frame("LevelSetpoint", 0.003, key=bytes(16), Mode=3, Counter=1, Freshness=2),
    ]
    for k, attack in enumerate(attacks):
        t = 0.003 + 0.001 * k
        ecu.step(t, [attack, sender_frame("TankLevel", t, Counter=level, Level=0.5)])
        level += 1
        assert ecu.state is EcuState.FAILSAFE
    assert ecu.counters.resets == 1
    assert ecu.counters.rejected == {
        "LevelSetpoint:stale_freshness": 1,
        "LevelSetpoint:auth_failed": 3,
    }
    ecu.step(0.01, [cmd.frame(0.01, Setpoint=0.0, Mode=int(Mode.RESET))])
    ecu.step(0.011, [sender_frame("TankLevel", 0.011, Counter=level, Level=0.5)])
    assert ecu.counters.resets == 2 and ecu.state is EcuState.RUN


def test_the_freshness_window_is_256_values():
    """Lost commands: up to 255 in a row, the next is still taken (its 8 low bits place it
    among the next 256 values); after 256 or more the whole freshness cannot be rebuilt and
    commands are refused."""
    ecu = _ecu()
    ecu.step(0.0, [sender_frame("LevelSetpoint", 0.0, Setpoint=0.1, Mode=1, Freshness=1)])
    ecu.step(0.001, [sender_frame("LevelSetpoint", 0.001, Setpoint=0.2, Counter=1, Freshness=257)])
    assert ecu.setpoint_m == 0.2
    ecu.step(
        0.002, [sender_frame("LevelSetpoint", 0.002, Setpoint=0.3, Counter=2, Freshness=257 + 257)]
    )
    assert ecu.setpoint_m == 0.2 and ecu.counters.rejected == {"LevelSetpoint:auth_failed": 1}


@settings(max_examples=200, derandomize=True, deadline=None)  # the same frames every run
@given(
    st.lists(
        st.tuples(st.sampled_from([0x200, 0x110, 0x120, 0x300, 0x7FF]), st.binary(max_size=8)),
        max_size=40,
    )
)
def test_random_frames_never_move_the_setpoint_or_mode(frames):
    """Random payloads on the command id and others (cangen's): never a setpoint or a mode
    change, every command refused and counted, never an exception."""
    ecu = _ecu()
    cmd = Commander()
    ecu.step(0.0, [cmd.frame(0.0, Setpoint=0.5, Mode=1)])
    inbox = [
        can.Message(timestamp=0.001, arbitration_id=i, is_extended_id=False, data=d)
        for i, d in frames
    ]
    ecu.step(0.001, inbox)
    assert (ecu.setpoint_m, ecu.mode) == (0.5, Mode.AUTO)
    commands = sum(1 for i, _ in frames if i == 0x200)
    refused = sum(v for k, v in ecu.counters.rejected.items() if k.startswith("LevelSetpoint:"))
    assert refused == commands and ecu.counters.accepted["LevelSetpoint"] == 1


def test_a_restarted_ecu_keeps_the_freshness(tmp_path):
    """The fault plan's restart: the new ECU refuses a replay of a command from before."""
    nodes = build_nodes(Scenario(name="x"))
    cmd = Commander()
    first = cmd.frame(0.0, Setpoint=1.0, Mode=1)
    nodes.ecu.step(0.0, [first, cmd.frame(0.0, Setpoint=0.5, Mode=1)])
    again = nodes.make_ecu()
    again.step(0.0, [first])
    assert again.counters.rejected == {"LevelSetpoint:stale_freshness": 1}
    assert again.command_freshness == 2


# -- keys -----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("", "16 bytes (32 hex digits), got 0"),
        ("0011", "got 2"),
        ("zz" * 16, "hex digits"),
        ("00" * 17, "got 17"),
    ],
)
def test_a_bad_key_file_names_the_file(tmp_path, text, words):
    path = tmp_path / "k"
    path.write_text(text)
    with pytest.raises(secoc.SecOCKeyError, match=re.escape(words)) as err:
        secoc.read_key_file(path)
    assert str(err.value).startswith(f"{path}:")


def test_a_key_file_may_end_in_a_newline(tmp_path):
    path = tmp_path / "k"
    path.write_text("00112233445566778899AABBCCDDEEFF\n")
    assert secoc.read_key_file(path) == bytes.fromhex("00112233445566778899aabbccddeeff")


def test_the_bench_key(tmp_path, monkeypatch):
    """Virtual time: the public key, whatever the environment; real time: the environment's,
    else a new random key per run; a key file wins everywhere."""
    monkeypatch.delenv(secoc.KEY_ENV, raising=False)
    s = Scenario(name="x")
    assert bench_key(s, realtime=False) == BENCH_KEY
    a, b = bench_key(s, realtime=True), bench_key(s, realtime=True)
    assert len(a) == 16 and a != b and BENCH_KEY not in (a, b)
    with pytest.raises(ConfigError, match="no SecOC key for the running nodes"):
        bench_key(s, realtime=True, generate=False)
    monkeypatch.setenv(secoc.KEY_ENV, "11" * 16)
    assert bench_key(s, realtime=True) == bytes([0x11] * 16)
    assert bench_key(s, realtime=False) == BENCH_KEY
    monkeypatch.setenv(secoc.KEY_ENV, "nope")
    with pytest.raises(ConfigError, match=f"^{secoc.KEY_ENV}: the SecOC key must be hex"):
        bench_key(s, realtime=True)
    path = tmp_path / "k"
    path.write_text("22" * 16)
    keyed = s.with_settings([("ecu.key_file", str(path))])
    assert bench_key(keyed, realtime=True) == bench_key(keyed, realtime=False) == bytes([0x22] * 16)


def test_virtual_time_with_a_key_file_is_signed_with_it(tmp_path):
    path = tmp_path / "k"
    path.write_text("33" * 16)
    s = Scenario(name="x").with_settings([("run.duration_s", 0.2), ("ecu.key_file", str(path))])
    result = run_scenario(s, tmp_path / "x.log")
    assert result.ecu["rejected"] == {} and result.ecu["accepted"]["LevelSetpoint"] > 1
    with can.LogReader(str(result.log)) as reader:
        first = next(m for m in reader if m.arbitration_id == 0x200)
    values = DB.decode_message(0x200, first.data, decode_choices=False)
    expected = sender_frame(
        "LevelSetpoint", 0, key=bytes([0x33] * 16), **{k: values[k] for k in ("Setpoint", "Mode")}
    )
    assert bytes(first.data) == bytes(expected.data)


@pytest.mark.slow
def test_the_ecu_process_takes_its_key_from_the_environment_only(tmp_path):
    """No key: exit 2, one line; the key is never an option's value (--key-file is a path)."""
    env = {k: v for k, v in os.environ.items() if k != secoc.KEY_ENV}
    run = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--bus", "virtual:k", "--duration", "0.01"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert run.returncode == 2
    assert run.stderr.strip().splitlines() == [
        "firmware_sim: error: no SecOC key: give --key-file FILE (ecu.key_file) or "
        "$HILBENCH_SECOC_KEY (32 hex digits)"
    ]


@pytest.mark.slow
def test_a_bad_key_in_the_environment_is_one_line_naming_the_variable():
    env = dict(os.environ, HILBENCH_SECOC_KEY="0123")
    run = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--bus", "virtual:k", "--duration", "0.01"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines() == [
        "firmware_sim: error: HILBENCH_SECOC_KEY: the SecOC key must be 16 bytes "
        "(32 hex digits), got 2"
    ]


def test_the_freshness_of_attached_sessions_is_kept_by_key_not_the_key(tmp_path, monkeypatch):
    from hilbench.realtime import freshness_state_path, load_freshness, save_freshness

    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path))
    key = bytes(range(16))
    path = freshness_state_path(key)
    assert path.parent == tmp_path / "hilbench" and key.hex() not in path.name
    assert freshness_state_path(bytes(16)) != path
    assert load_freshness(path) == 0  # no session yet
    save_freshness(path, 1234)
    assert load_freshness(path) == 1234 and path.read_text() == "1234\n"
    path.write_text("garbage")
    with pytest.raises(ConfigError, match=f"^{path}: not a freshness value"):
        load_freshness(path)


def test_the_report_says_what_commands_were_refused():
    from hilbench.reporting import commands_refused_line

    assert commands_refused_line({"rejected": {"TankLevel:wrong_crc": 3}}) is None
    assert commands_refused_line({}) is None  # attached: the ECU's counters are elsewhere
    line = commands_refused_line(
        {
            "accepted": {"LevelSetpoint": 40},
            "rejected": {"LevelSetpoint:stale_freshness": 2, "LevelSetpoint:auth_failed": 3},
        }
    )
    assert line == (
        "commands refused by the ECU: 3 not authentic (MAC), 2 replayed (stale freshness); "
        "40 accepted"
    )
