"""hilbench.faults: each fault's effect on the log, decoded with python-can and cantools and
checked against hand-computed counts; the --fault grammar and its errors; determinism."""

from __future__ import annotations

import math

import can
import cantools
import pytest

import pump_dbc
from conftest import DBC
from firmware_sim import EcuConfig
from hilbench.cli import main
from hilbench.errors import ConfigError
from hilbench.faults import Fault, parse_fault
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import RunConfig
from plant_sim import SensorConfig

DB = cantools.database.load_file(str(DBC))
ID = {m.name: m.frame_id for m in DB.messages}


def _run(tmp_path, *faults, duration_s=2.5):
    s = Scenario(
        name="PID 12/15/3",
        run=RunConfig(duration_s=duration_s),
        ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.01, phase_s=0.001),
        sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
        faults=faults,
    )
    log = tmp_path / "f.log"
    return run_scenario(s, log), list(can.LogReader(str(log)))


def _frames(msgs, name, t0=-math.inf, t1=math.inf):
    return [m for m in msgs if m.arbitration_id == ID[name] and t0 <= m.timestamp < t1 - 1e-12]


def _crc_ok(name, data):
    codec = pump_dbc.FrameCodec(DB, name)
    return data[0] == pump_dbc.profile2_crc(bytearray(data), codec.data_id)


def test_drop_window_removes_every_level_frame_in_it(tmp_path):
    r, msgs = _run(tmp_path, "drop:TankLevel@1.0-1.5")
    assert _frames(msgs, "TankLevel", 1.0, 1.5) == []
    assert len(_frames(msgs, "TankLevel", 0.9, 1.0)) == 10  # 10 ms sensor: untouched outside
    assert len(_frames(msgs, "TankLevel", 1.5, 1.6)) == 10
    assert r.faults["faults"][0]["dropped"] == 50  # 0.5 s / 10 ms


def test_drop_probability_is_seeded(tmp_path):
    import random

    r, msgs = _run(tmp_path, "drop:TankLevel:p=0.2,seed=3")
    rng = random.Random("3/0")
    n_total = len(_frames(msgs, "TankLevel")) + r.faults["faults"][0]["dropped"]
    expected = sum(rng.random() < 0.2 for _ in range(n_total))
    assert r.faults["faults"][0]["dropped"] == expected > 0


def test_delay_shifts_frames_by_the_delay(tmp_path):
    r, msgs = _run(tmp_path, "delay:TankLevel:0.02@1-2")
    assert r.faults["faults"][0]["delayed"] == 100
    assert _frames(msgs, "TankLevel", 1.0, 1.02) == []  # the first delayed one lands at 1.02
    # the frame stamped 1.52 s is the sample of 1.50 s: sample 150, alive counter 150 mod 16
    (late,) = [
        m for m in msgs if m.arbitration_id == ID["TankLevel"] and abs(m.timestamp - 1.52) < 1e-9
    ]
    assert late.data[1] & 0x0F == 150 % 16
    assert len(_frames(msgs, "TankLevel", 2.05, 2.1)) == 5  # on time again after the window


def test_crc_window_every_voltage_frame_fails_and_the_plant_counts_exactly_those(tmp_path):
    r, msgs = _run(tmp_path, "crc:MotorVoltage@2-2.1")
    window = _frames(msgs, "MotorVoltage", 2.0, 2.1)
    assert len(window) == 10 and not any(_crc_ok("MotorVoltage", m.data) for m in window)
    outside = [m for m in _frames(msgs, "MotorVoltage") if not 2.0 <= m.timestamp < 2.1]
    assert all(_crc_ok("MotorVoltage", m.data) for m in outside)
    assert r.plant["rejected"] == {"wrong_crc": 10}
    assert r.faults["faults"][0]["corrupted"] == 10


def test_counter_window_repeats_the_last_counter_with_a_good_crc(tmp_path):
    r, msgs = _run(tmp_path, "counter:TankLevel@2-2.1")
    before = _frames(msgs, "TankLevel", 1.99, 2.0)[0].data[1] & 0x0F
    window = _frames(msgs, "TankLevel", 2.0, 2.1)
    assert len(window) == 10
    assert all(m.data[1] & 0x0F == before and _crc_ok("TankLevel", m.data) for m in window)
    assert r.ecu["rejected"] == {"TankLevel:repeated": 10}


def test_a_window_of_fifteen_frames_aliases_the_four_bit_counter_once(tmp_path):
    """The alive counter has 4 bits. After 15 frames stuck at counter c, the plant's next
    genuine frame carries c + 16, which is c again: the ECU, whose last accepted counter is
    still c, sees it as repeated too (AUTOSAR profile 2 cannot tell), and the frame after
    that (c + 17, one on) is accepted. So 16 rejections for 15 corrupted frames."""
    r, msgs = _run(tmp_path, "counter:TankLevel@2-2.15")
    before = _frames(msgs, "TankLevel", 1.99, 2.0)[0].data[1] & 0x0F
    assert len(_frames(msgs, "TankLevel", 2.0, 2.15)) == 15
    first_after = _frames(msgs, "TankLevel", 2.15, 2.16)[0]
    assert first_after.data[1] & 0x0F == before  # genuine, good CRC, and the same counter
    assert _crc_ok("TankLevel", first_after.data)
    assert r.faults["faults"][0]["corrupted"] == 15
    assert r.ecu["rejected"] == {"TankLevel:repeated": 16}


def test_freeze_holds_the_sent_level_while_the_true_level_moves(tmp_path):
    r, msgs = _run(tmp_path, "freeze:TankLevel@1-2")
    levels = {
        round(m.timestamp, 6): DB.decode_message(ID["TankLevel"], m.data)["Level"]
        for m in _frames(msgs, "TankLevel", 1.0, 2.0)
    }
    assert len(levels) == 100 and len(set(levels.values())) == 1
    # the true level (the probe, ms after the step) is not constant in the window
    t = r.t + r.step_time_s
    inside = r.level_m[(t >= 1.0) & (t < 2.0)]
    assert inside.max() - inside.min() > 1e-3
    assert r.faults["faults"][0]["frozen_samples"] == 99  # the first sample in it is the value
    after = _frames(msgs, "TankLevel", 2.0, 2.1)
    assert len({bytes(m.data[2:]) for m in after}) > 1  # live again


@pytest.mark.parametrize(
    "node,names", [("plant", ("TankLevel", "PumpSpeed")), ("ecu", ("MotorVoltage", "EcuStatus"))]
)
def test_silence_sends_nothing_in_the_window_and_again_after(tmp_path, node, names):
    r, msgs = _run(tmp_path, f"silence:{node}@1-1.5")
    for name in names:
        assert _frames(msgs, name, 1.0, 1.5) == []
        assert len(_frames(msgs, name, 1.5, 1.6)) >= 9
    f = r.faults["faults"][0]
    assert len(f["down_at_s"]) == 1 and 1.0 <= f["down_at_s"][0] < 1.01 and f["up_at_s"] == [1.5]
    if node == "plant":  # restarted: its alive counter starts again at 0
        assert _frames(msgs, "TankLevel", 1.5, 1.6)[0].data[1] & 0x0F == 0


def test_a_restarted_ecu_never_sees_what_arrived_while_it_was_down(tmp_path):
    """A rebooted controller's receive buffer starts empty: the fresh ECU accepts exactly the
    level and speed frames sent from its restart on (the log's count; the run ends before
    the ECU steps on those of its last instant), none of the 50 of each the plant sent in
    the 0.5 s it was down."""
    r, msgs = _run(tmp_path, "silence:ecu@1-1.5")
    end = r.step_time_s + 2.5
    for name in ("TankLevel", "PumpSpeed"):
        assert len(_frames(msgs, name, 1.0, 1.5)) == 50
        assert r.ecu["accepted"][name] == len(_frames(msgs, name, 1.5, end)) == 150


def test_send_errors_are_counted_and_the_run_completes(tmp_path):
    r, msgs = _run(tmp_path, "send-error:ecu@1-1.1")
    assert _frames(msgs, "MotorVoltage", 1.0, 1.1) == []
    # 10 control cycles x (MotorVoltage + EcuStatus + 2 PID-term frames)
    assert r.faults["send_errors"] == r.faults["faults"][0]["send_errors"] == 40
    assert len(_frames(msgs, "MotorVoltage", 1.1, 1.2)) == 10


def test_same_faults_same_log_bytes(tmp_path):
    faults = ("drop:TankLevel:p=0.3,seed=1", "delay:PumpSpeed:0.005@1-2", "silence:ecu@1.2-1.4")
    _run(tmp_path, *faults)
    first = (tmp_path / "f.log").read_bytes()
    _run(tmp_path, *faults)
    assert (tmp_path / "f.log").read_bytes() == first


@pytest.mark.parametrize(
    "text,fault",
    [
        ("drop:TankLevel@1.0-1.5", Fault("drop", "TankLevel", 1.0, 1.5)),
        ("drop:TankLevel:p=0.2", Fault("drop", "TankLevel", p=0.2)),
        ("delay:TankLevel:0.02@1-2", Fault("delay", "TankLevel", 1.0, 2.0, delay_s=0.02)),
        ("silence:plant@1-", Fault("silence", "plant", 1.0)),
        ("send-error:ecu@step+0.5-1", Fault("send-error", "ecu", 0.5, 1.0, after_step=True)),
    ],
)
def test_grammar(text, fault):
    assert parse_fault(text) == fault
    assert parse_fault(fault.spec()) == fault


@pytest.mark.parametrize(
    "spec,words",
    [
        ("zap:TankLevel", "unknown fault kind"),
        ("drop", "TARGET"),
        ("drop:TankLevel@2-1", "end must be after"),
        ("drop:TankLevel@a-1", "window start"),
        ("delay:TankLevel", "SECONDS"),
        ("crc:TankLevel:p=0.5", "drop only"),
        ("drop:TankLevel:q=1", "p=PROBABILITY"),
        ("drop:Nope@1-2", "no message 'Nope'"),
        ("silence:pump@1-2", "no node 'pump'"),
        ("crc:EcuPidTerms1@1-2", "no E2E"),
        ("freeze:MotorVoltage@1-2", "freeze applies"),
    ],
)
def test_cli_errors_are_one_line_exit_2(tmp_path, capsys, spec, words):
    """Grammar errors come from argparse (SystemExit 2), the DBC/node checks from the run
    (status 2): either way one line naming --fault or faults, no traceback."""
    try:
        status = main(["run", "--duration", "1", "--out", str(tmp_path), "--fault", spec])
    except SystemExit as exc:
        status = exc.code
    assert status == 2
    err = capsys.readouterr().err.strip()
    last = err.splitlines()[-1]
    assert words in last and ("--fault" in last or "faults:" in last)
    assert "Traceback" not in err


def test_scenario_names_the_bad_fault():
    with pytest.raises(ConfigError, match=r"faults: \[1\]: unknown fault kind"):
        Scenario(name="x", faults=("drop:TankLevel", "zap:x"))


def test_json_has_a_faults_section(tmp_path):
    import json

    assert (
        main(["run", "--duration", "1", "--out", str(tmp_path), "--fault", "drop:TankLevel@1-1.2"])
        == 0
    )
    row = json.loads((tmp_path / "run.json").read_text())["runs"][0]
    assert row["faults"]["faults"][0]["dropped"] == 20 and row["prediction"] is None
