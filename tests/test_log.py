"""The candump log: deterministic, decodable by cantools' CLI, and the JSON's source of truth."""

from __future__ import annotations

import re
import subprocess
import sys

import can
import cantools
import control
import numpy as np
import pytest

from conftest import DBC
from firmware_sim import EcuConfig
from hilbench.metrics import step_metrics
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import RunConfig
from plant_sim import SensorConfig

LINE = re.compile(r"^\((\d+\.\d{6})\) vcan0 ([0-9A-F]{3})#([0-9A-F]{16}) R$")


def _short(interface="hilbench"):
    return Scenario(
        name="PID 12/15/3",
        run=RunConfig(duration_s=1.5, interface=interface),
        ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.001, phase_s=0.0),
        sensors=SensorConfig(level_period_s=0.001, speed_period_s=0.001),
    )


@pytest.mark.slow
def test_same_inputs_give_a_byte_identical_log(tmp_path):
    a = run_scenario(_short(), tmp_path / "a.log")
    b = run_scenario(_short(), tmp_path / "b.log")
    assert (tmp_path / "a.log").read_bytes() == (tmp_path / "b.log").read_bytes()
    assert a.bench == b.bench


@pytest.mark.slow
def test_the_log_is_what_can_logger_writes(tmp_path, monkeypatch):
    """The recorder builds the candump writer itself (can.Logger costs ~3 ms a call):
    the bytes must be python-can's own."""
    import hilbench.recorder

    fast = run_scenario(_short(), tmp_path / "fast.log")
    monkeypatch.setattr(
        hilbench.recorder, "_open_writer", lambda path, *zero: can.Logger(str(path))
    )
    slow = run_scenario(_short(), tmp_path / "logger.log")
    assert fast.log.read_bytes() == slow.log.read_bytes()
    assert type(can.Logger(str(tmp_path / "x.log"))) is can.CanutilsLogWriter


@pytest.mark.slow
def test_a_run_to_devnull_writes_no_log_and_measures_the_same(tmp_path):
    import os

    from hilbench.errors import ConfigError
    from hilbench.recorder import Recorder
    from hilbench.traffic import TrafficStats

    kept = run_scenario(_short(), tmp_path / "kept.log")
    none = run_scenario(_short(), os.devnull)
    assert none.bench == kept.bench and none.frames == kept.frames
    assert list(tmp_path.iterdir()) == [tmp_path / "kept.log"]
    db = cantools.database.load_file(str(DBC))
    with pytest.raises(ConfigError, match="reads the level back from its log"):
        Recorder(os.devnull, db.get_message_by_name("TankLevel"), traffic=TrafficStats(db))


@pytest.mark.slow
def test_both_interfaces_carry_the_same_traffic(tmp_path):
    """python-can's own virtual bus and ours: same frames, same order, same bytes."""
    run_scenario(_short(interface="hilbench"), tmp_path / "lean.log")
    run_scenario(_short(interface="virtual"), tmp_path / "virtual.log")
    assert (tmp_path / "lean.log").read_bytes() == (tmp_path / "virtual.log").read_bytes()


def test_log_is_candump_format(tmp_path):
    r = run_scenario(_short(), tmp_path / "run.log")
    lines = (tmp_path / "run.log").read_text().splitlines()
    assert len(lines) == sum(r.frames.values())
    assert all(LINE.match(line) for line in lines), next(x for x in lines if not LINE.match(x))
    times = [float(LINE.match(x).group(1)) for x in lines]
    assert times == sorted(times)


@pytest.mark.slow
def test_cantools_decode_cli_decodes_every_frame(paper_run):
    """``cantools decode dbc/pump.dbc < log``: no unknown id, no wrong size, no failure."""
    out, data = paper_run
    run = next(r for r in data["runs"] if r["name"] == "PID 12/15/3")
    log = out / run["log"]
    with open(log) as stdin:
        decoded = subprocess.run(
            [sys.executable, "-m", "cantools", "decode", "--single-line", str(DBC)],
            stdin=stdin,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.splitlines()
    n_frames = sum(run["frames"].values())
    assert len(decoded) == n_frames
    names = {
        "MotorVoltage",
        "TankLevel",
        "PumpSpeed",
        "LevelSetpoint",
        "EcuStatus",
        "EcuPidTerms1",
        "EcuPidTerms2",
    }
    bad = [x for x in decoded if x.split(" :: ", 1)[1].split("(", 1)[0] not in names]
    assert bad == []


def _decoded_level(log_path):
    """Level frames of a log, decoded here with cantools' Database (not the bench's codec)."""
    import cantools

    db = cantools.database.load_file(str(DBC))
    t, h = [], []
    with can.LogReader(str(log_path)) as reader:
        for msg in reader:
            if msg.arbitration_id == 0x110:
                t.append(msg.timestamp)
                h.append(db.decode_message(msg.arbitration_id, msg.data)["Level"])
    return np.array(t), np.array(h)


@pytest.mark.slow
@pytest.mark.parametrize("case", ["P 10", "PD 10/5", "PID 12/15/3", "PID 9/15/2"])
def test_metrics_from_the_decoded_log_equal_the_json(paper_run, case):
    out, data = paper_run
    run = next(r for r in data["runs"] if r["name"] == case)
    t, h = _decoded_level(out / run["log"])
    again = step_metrics(t, h, t_step=run["step_time_s"])
    lsb = 1e-6
    bus = run["bus"]
    assert again.steady_state == pytest.approx(bus["steady_state"], abs=lsb)
    assert again.overshoot_pct == pytest.approx(bus["overshoot_pct"], abs=100 * 2 * lsb)
    assert again.rise_time_s == pytest.approx(bus["rise_time_s"], abs=1e-6)
    assert again.settling_time_s == pytest.approx(bus["settling_time_s"], abs=1e-6)
    # At the paper preset the bus samples the true level every ms: the same figures, to a
    # step of the bus signal's resolution.
    bench = run["bench"]
    assert bench["steady_state"] == pytest.approx(bus["steady_state"], abs=lsb)
    assert bench["overshoot_pct"] == pytest.approx(bus["overshoot_pct"], abs=100 * 2 * lsb)
    assert bench["rise_time_s"] == pytest.approx(bus["rise_time_s"], abs=1e-5)
    assert bench["settling_time_s"] == pytest.approx(bus["settling_time_s"], abs=1e-5)
    # And python-control's step_info on the decoded series (no interpolation: one sample).
    keep = t >= run["step_time_s"]
    info = control.step_info(h[keep], T=t[keep] - run["step_time_s"])
    assert info["Overshoot"] == pytest.approx(bus["overshoot_pct"], abs=1e-3)
    assert info["RiseTime"] == pytest.approx(bus["rise_time_s"], abs=1.01e-3)
    assert info["SettlingTime"] == pytest.approx(bus["settling_time_s"], abs=1.01e-3)


def test_an_interrupted_run_leaves_a_complete_log(tmp_path, monkeypatch):
    """Ctrl-C in the middle of a run: every frame sent until then is in the log, whole.

    The interrupt is injected by patching the plant's step to raise KeyboardInterrupt at
    t = 0.3 s (a fake for a test about logging). By then, at 1 ms everywhere: the plant sent
    2 frames per ms for 300 ms, the ECU 300 voltage frames and 30 x 3 status frames, and the
    tester setpoints at 0, 0.1, 0.2 and 0.3 s (it runs before the plant at an instant).
    """
    from plant_sim import PlantNode

    real_step = PlantNode.step

    def step(self, now, inbox):
        if now >= 0.3:
            raise KeyboardInterrupt
        return real_step(self, now, inbox)

    monkeypatch.setattr(PlantNode, "step", step)
    with pytest.raises(KeyboardInterrupt):
        run_scenario(_short(), tmp_path / "cut.log")
    lines = (tmp_path / "cut.log").read_text().splitlines()
    assert all(LINE.match(x) for x in lines)
    assert len(lines) == 600 + 300 + 90 + 4
    assert lines[-1].startswith("(0.300000) vcan0 200#")
    with can.LogReader(str(tmp_path / "cut.log")) as reader:
        assert sum(1 for _ in reader) == len(lines)
