"""The ``bench`` fixture (``hilbench.testing.Bench`` through ``hilbench.pytest_plugin``) against
independent oracles: frame counts from the DBC's cycle times (read here with cantools), the
steady states of the paper's equations, E2E CRCs computed by cantools, hand-counted
schedules. Wall time is measured in tools/bench_fixture_speed.py, never here."""

from __future__ import annotations

import importlib.metadata
import re
import subprocess
import sys
import threading
from pathlib import Path

import can
import cantools
import numpy as np
import pytest
from cantools.autosar import compute_profile2_crc

from hilbench.errors import ConfigError
from hilbench.testing import Bench
from hilbench.wire import WireConfig

ROOT = Path(__file__).resolve().parents[1]
DB = cantools.database.load_file(str(ROOT / "dbc" / "pump.dbc"))


def cycle_s(name: str) -> float:
    """The message's GenMsgCycleTime, straight from the DBC file."""
    return DB.get_message_by_name(name).cycle_time / 1000.0


def open_loop_gain() -> float:
    """The plant's steady level per volt from the paper's equations (4), (5), (11) and its
    parameters (J, b, Kt, Ke, R, L, A, Rf, Kf = 0.01, 0.1, 0.1, 0.01, 1, 0.5, 0.5, 0.5, 1):
    at rest b w = Kt i and R i + Ke w = V, so w/V = Kt / (R b + Ke Kt); h = Rf w / Kf."""
    kt, b, ke, r, rf, kf = 0.1, 0.1, 0.01, 1.0, 0.5, 1.0
    return rf / kf * kt / (r * b + ke * kt)


# -- the plugin ---------------------------------------------------------------------------


def test_the_fixture_comes_from_the_installed_plugin(request):
    points = importlib.metadata.entry_points(group="pytest11")
    assert {(p.name, p.value) for p in points} >= {("hilbench", "hilbench.pytest_plugin")}
    plugin = request.config.pluginmanager.get_plugin("hilbench")
    assert plugin is not None and plugin.__name__ == "hilbench.pytest_plugin"
    assert hasattr(plugin, "bench")
    assert "def bench" not in (ROOT / "tests" / "conftest.py").read_text()  # no local one


@pytest.mark.slow
def test_a_project_without_conftest_gets_it_and_it_cleans_up_after_a_failure(pytester_dir):
    """A fresh directory, no conftest: the first test fails with a real-time bench running;
    the second finds no bench thread and no open bus left."""
    result = pytester_dir
    assert result.returncode == 1, result.stdout
    assert re.search(r"1 failed, 1 passed", result.stdout), result.stdout
    assert "AssertionError: on purpose" in result.stdout


@pytest.fixture
def pytester_dir(tmp_path):
    (tmp_path / "test_user.py").write_text(
        "import threading\n"
        "import can.interfaces.virtual\n"
        "import hilbench.vbus\n\n"
        "def test_fails_with_a_bench_running(bench):\n"
        "    bench.start(realtime=True, bus='virtual:user-rt')\n"
        "    bench.advance(0.05)\n"
        "    assert False, 'on purpose'\n\n"
        "def test_nothing_is_left(bench):\n"
        "    bench.start()\n"
        "    bench.advance(0.1)\n"
        "    assert bench.state == 'RUN'\n"
        "    names = [t.name for t in threading.enumerate() if t.name.startswith('bench-')]\n"
        "    assert names == []\n"
        "    assert not any(can.interfaces.virtual.channels.values())\n"
        "    assert list(hilbench.vbus._channels) == [bench.scenario.run.channel]\n"
    )
    return subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "test_user.py"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )


def example_code() -> str:
    """The example file's text between its markers."""
    examples = (ROOT / "tests" / "test_bench_examples.py").read_text()
    return examples.split("# bench-examples:begin\n")[1].split("# bench-examples:end")[0]


def test_readme_holds_an_example_test_as_written():
    """README.md's example (its imports and a whole test function) is the example file's
    text: the example a user copies is one the suite runs."""
    readme = (ROOT / "README.md").read_text()
    block = readme.split("<!-- bench-example:begin -->\n```python\n")[1].split("```\n")[0]
    assert "def test_" in block
    assert block in example_code().replace("import pytest\n\n", "", 1)


def test_the_docs_include_the_example_file_itself():
    """The how-to page shows the three examples by including the file between its markers,
    so it cannot hold a copy that drifts."""
    page = (ROOT / "docs" / "howto" / "regression.md").read_text()
    assert "```{literalinclude} ../../tests/test_bench_examples.py" in page
    assert ':start-after: "# bench-examples:begin"' in page
    assert ':end-before: "# bench-examples:end"' in page


# -- time and frames ----------------------------------------------------------------------


def test_one_second_has_the_dbc_cycle_counts(bench):
    bench.start()
    bench.advance(1.0)
    assert bench.now == 1.0
    for name in (
        "MotorVoltage",
        "TankLevel",
        "PumpSpeed",
        "EcuStatus",
        "EcuPidTerms1",
        "EcuPidTerms2",
        "LevelSetpoint",
    ):
        t, _ = bench.series(f"{name}.{DB.get_message_by_name(name).signals[-1].name}")
        period = cycle_s(name)
        # The plant and the tester send at 0, T, 2T, ...; the ECU's task runs 1 ms after the
        # sensors' sample (the model's default phase): at 1 ms + k T. Never at 1.0 s itself:
        # [0, 1) holds 1/T of each.
        first = 0.001 if DB.get_message_by_name(name).senders == ["ECU"] else 0.0
        assert t.size == round(1.0 / period), name
        np.testing.assert_allclose(t, first + np.arange(t.size) * period, atol=1e-12)


@pytest.mark.parametrize(
    "wire", [None, WireConfig(bitrate=500_000, latency_s=0.0013, jitter_s=0.0004, seed=3)]
)
def test_advancing_in_pieces_is_one_run(tmp_path, wire):
    """The runtime resumes where it stopped (with a wire too, whose deliveries fall between
    the nodes' instants): the same frames, to the byte, in the log."""
    logs = []
    for pieces in ([1.7], [0.0, 0.7, 1.0], [0.005] * 340):
        with Bench(tmp_path / str(len(pieces))) as bench:
            bench.start(wire=wire, faults=["delay:TankLevel:0.003@0.5-1"])
            bench.advance(0.35)
            bench.set_setpoint(1.0)
            for dt in pieces:
                bench.advance(dt)
            bench.stop()
            logs.append(bench.log.read_bytes())
    assert logs[0] == logs[1] == logs[2]
    if wire is None:  # [0, 2.05 s): six 10 ms messages 205 times; LevelSetpoint at 0, 0.1,
        # 0.2, 0.3, then at once at 0.35 s and every 0.1 s from there to 1.95 s (17)
        assert logs[0].count(b"\n") == 205 * 6 + 4 + 17


def test_a_setpoint_goes_out_at_once_then_every_cycle(bench):
    bench.start()
    bench.advance(0.55)
    bench.set_setpoint(0.5)
    bench.advance(0.45)
    t, sp = bench.series("LevelSetpoint.Setpoint")
    # 0, 0.1, ..., 0.5 at 0 m; at once at 0.55 s, then every 100 ms from there.
    expected_t = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.55, 0.65, 0.75, 0.85, 0.95]
    np.testing.assert_allclose(t, expected_t, atol=1e-12)
    np.testing.assert_array_equal(sp, [0.0] * 6 + [0.5] * 5)
    assert bench.setpoint_time == pytest.approx(0.55)
    assert bench.signal("LevelSetpoint.Mode") == "AUTO"


@pytest.mark.slow
def test_p_controller_settles_at_the_papers_steady_state(bench):
    """P 10: h = Kp K / (1 + Kp K) of the setpoint (K the open loop's 0.495, so 4.95/5.95 of
    it, Table I's 0.832)."""
    k = open_loop_gain()
    bench.start(settings={"ecu.kp": 10, "ecu.ki": 0, "ecu.kd": 0, "ecu.phase_s": 0.0})
    bench.set_setpoint(1.0)
    bench.advance(60.0)  # 60 simulated seconds
    assert bench.nodes.ecu.counters.control_cycles == 6000
    h = 10 * k / (1 + 10 * k)
    assert h == pytest.approx(4.95 / 5.95, abs=2e-5)
    # The loop sees the level in 1 um steps and commands the voltage in 0.1 mV steps: at
    # rest h is off by up to 0.5 um x 10 K / (1 + 10 K) + 0.05 mV x K / (1 + 10 K), 4.6 um.
    tol = 0.5e-6 * 10 * k / (1 + 10 * k) + 0.5e-4 * k / (1 + 10 * k)
    m = bench.metrics()
    assert m.steady_state == pytest.approx(h, abs=tol)
    assert bench.signal("TankLevel.Level") == pytest.approx(h, abs=tol + 0.5e-6)
    assert m.initial == 0.0


@pytest.mark.slow
def test_open_loop_settles_at_the_plant_gain(bench):
    bench.start(settings={"run.open_loop": True})
    assert bench.nodes.tester.mode == "OPEN_LOOP"
    bench.set_setpoint(1.0)  # OPEN_LOOP: 1 V per metre of setpoint
    bench.advance(30.0)
    assert bench.signal("MotorVoltage.Voltage") == pytest.approx(1.0)
    assert bench.metrics().steady_state == pytest.approx(open_loop_gain(), rel=1e-5)


def test_expect_waits_for_the_value_and_returns_the_frame(bench):
    bench.start(settings={"ecu.phase_s": 0.0})  # the task at the sample
    bench.set_setpoint(1.0)
    frame = bench.expect("TankLevel", within=5.0, Level=lambda h: h >= 0.5)
    assert frame.name == "TankLevel" and frame["Level"] >= 0.5
    # Within half a Level step (0.5 um) is equal; it returned after the frame's instant.
    assert bench.now > frame.t
    t, h = bench.series("TankLevel.Level")
    assert t[-1] == frame.t and h[-2] < 0.5 <= h[-1]
    status = bench.expect("EcuStatus", within=0.0, State="RUN", Mode="AUTO")
    assert status["State"] == "RUN" and status.t == pytest.approx(frame.t + 0.01)


def test_expect_tolerance_is_half_a_dbc_step(bench):
    bench.start()
    bench.advance(0.05)
    bench.set_setpoint(0.0, mode="OPEN_LOOP")
    bench.expect("MotorVoltage", within=0.02, Voltage=0.0 + 0.00004)  # 0.4 of 0.1 mV
    with pytest.raises(AssertionError):
        bench.expect("MotorVoltage", within=0.02, Voltage=0.0 + 0.00006)


def test_expect_failure_says_what_came_last(bench):
    bench.start(settings={"ecu.phase_s": 0.0})  # the task at the sample
    bench.advance(0.5)
    with pytest.raises(AssertionError) as err:
        bench.expect("EcuStatus", within=0.05, State="FAILSAFE")
    text = str(err.value)
    assert "EcuStatus" in text and "State = 'FAILSAFE'" in text
    assert "had State = 'RUN'" in text and "at t = 0.55 s" in text
    assert bench.now > 0.55  # the window was run through
    with pytest.raises(AssertionError, match="no EcuPidTerms1 frame came at all"):
        bench.start(faults=["silence:ecu@0-"])
        bench.expect("EcuPidTerms1", within=0.1)


def test_faults_in_virtual_time(bench):
    bench.start(
        faults=["drop:TankLevel@step+0.5-"], settings={"ecu.phase_s": 0.0}
    )  # 0.5 s after the first change
    bench.advance(1.0)
    bench.set_setpoint(1.0)
    bench.advance(0.2)
    bench.set_setpoint(0.8)  # a later change does not move the window
    bench.advance(0.8)
    # The last level frame at 1.49 s: FAILSAFE within 50 ms (5 cycles) + 10 ms of it.
    t, state = bench.series("EcuStatus.State")
    first = t[state == 3][0]
    assert 1.49 + 0.05 - 1e-9 <= first <= 1.49 + 0.06 + 1e-9
    assert bench.state == "FAILSAFE"
    assert bench.ecu.counters.failsafe_entries == 1


def test_a_silenced_ecu_restarts_as_a_new_node(bench):
    bench.start(faults=["silence:ecu@1-1.5"])
    first = bench.ecu
    bench.advance(2.0)
    assert bench.ecu is not first
    # The fresh ECU ran from 1.5 s: 50 cycles in [1.5, 2.0); the first ran 100 in [0, 1).
    assert bench.ecu.counters.control_cycles == 50
    assert first.counters.control_cycles == 100


def test_inject_before_time_starts_and_not_after(bench):
    bench.start()
    bench.inject("drop:TankLevel@0.5-")
    bench.advance(0.7)
    assert bench.state == "FAILSAFE"
    with pytest.raises(ConfigError, match=r"cannot be added to a running bench.*start\(faults="):
        bench.inject("drop:PumpSpeed@1-")
    with pytest.raises(ConfigError, match="no message 'NoSuch'"):
        bench.start()
        bench.inject("drop:NoSuch@1-")
    bench.advance(0.1)  # the bad fault was not kept
    assert bench.state == "RUN"


def test_send_is_e2e_protected_and_reaches_the_ecu(bench):
    bench.start()
    bench.advance(0.2)
    bench.send("LevelSetpoint", Setpoint=0.0, Mode="RESET")
    bench.send("TankLevel", Level=0.25)
    bench.advance(0.05)
    assert bench.ecu.counters.resets == 1
    bench.stop()
    sent = []
    level = DB.get_message_by_name("TankLevel")
    with can.LogReader(str(bench.log)) as reader:
        for msg in reader:
            if msg.arbitration_id == level.frame_id:
                values = level.decode(msg.data)
                data = bytes(msg.data)
                assert data[0] == compute_profile2_crc(data, 17)  # every level frame, ours too
                if values["Level"] == pytest.approx(0.25):
                    sent.append(msg.timestamp)
    assert sent == [pytest.approx(0.2)]


@pytest.mark.slow
def test_metrics_of_the_last_change_from_the_plant_truth(bench):
    bench.start(settings={"ecu.kp": 10, "ecu.ki": 0, "ecu.kd": 0, "ecu.phase_s": 0.0})
    bench.set_setpoint(1.0)
    bench.advance(30.0)
    bench.set_setpoint(0.5)
    bench.advance(30.0)
    k = 10 * open_loop_gain()
    m = bench.metrics()  # of the second step: from the first one's rest to half of it
    tol = 5e-6  # the quantisation of level and voltage, as in the test above
    assert m.initial == pytest.approx(k / (1 + k), abs=tol)
    assert m.steady_state == pytest.approx(0.5 * k / (1 + k), abs=tol)


# -- bad use --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call, match",
    [
        (
            lambda b: b.signal("NoSuch.Level"),
            r"bench.signal: no message 'NoSuch' in the DBC \(one of ",
        ),
        (
            lambda b: b.signal("TankLevel.Lvl"),
            r"TankLevel has no signal 'Lvl' \(one of Crc, Counter, Level\)",
        ),
        (lambda b: b.series("TankLevel"), r"expected 'Message.Signal', got 'TankLevel'"),
        (
            lambda b: b.expect("EcuStatus", within=0.1, Stat="RUN"),
            r"EcuStatus has no signal 'Stat'",
        ),
        (
            lambda b: b.expect("EcuStatus", within=0.1, State="FAILSAF"),
            r"EcuStatus.State has no value 'FAILSAF' \(one of INIT, RUN, DEGRADED, FAILSAFE\)",
        ),
        (lambda b: b.expect("NoSuch"), r"bench.expect: no message 'NoSuch'"),
        (lambda b: b.expect("EcuStatus", within=-1), r"within must be a finite number"),
        (lambda b: b.send("NoSuch"), r"bench.send: no message 'NoSuch'"),
        (lambda b: b.send("TankLevel", Crc=3), r"TankLevel.Crc is set by the E2E/SecOC codec"),
        (
            lambda b: b.send("TankLevel", Level=1e9),
            r"bench.send: TankLevel.Level = 1000000000.0 is outside",
        ),
        (lambda b: b.set_setpoint(1.0, mode="MANUAL"), r"mode 'MANUAL' is not in the DBC's"),
        (lambda b: b.set_setpoint(5000.0), r"setpoint 5000.0 m is outside LevelSetpoint.Setpoint"),
        (
            lambda b: b.advance(-0.1),
            r"bench.advance: seconds must be a finite number >= 0, got -0.1",
        ),
        (lambda b: b.advance(float("nan")), r"bench.advance: seconds must be"),
        (lambda b: b.metrics(), r"bench.metrics: no setpoint change has gone out yet"),
    ],
)
def test_bad_use_is_one_clear_error(bench, call, match):
    bench.start()
    with pytest.raises(ConfigError, match=match) as err:
        call(bench)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize(
    "call",
    [
        lambda b: b.advance(1.0),
        lambda b: b.set_setpoint(1.0),
        lambda b: b.signal("TankLevel.Level"),
        lambda b: b.now,
        lambda b: b.expect("EcuStatus"),
    ],
)
def test_using_it_before_start_says_start_first(bench, call):
    with pytest.raises(
        ConfigError, match=r"the bench is not started: call bench.start\(\.\.\.\) first"
    ):
        call(bench)


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"kpp": 1}, r"bench.start: no scenario section 'kpp'"),
        ({"kp": 1}, r"bench.start: kp= is now the setting 'ecu.kp'"),
        (
            {"settings": {"ecu.kpp": 1}},
            r"bench.start: ecu.kpp: unknown setting \(did you mean 'kp'",
        ),
        (
            {"settings": {"run.duration_s": 5}},
            r"bench.start: run.duration_s is the test's to drive",
        ),
        ({"settings": {"run.step_at_s": 1}}, r"bench.start: run.step_at_s is the test's to drive"),
        (
            {"settings": {"ecu.derivative_on": "level"}},
            r"ecu.derivative_on: expected 'error' or 'measurement', got 'level'",
        ),
        ({"faults": ["drop:NoSuch@1-"]}, r"faults: drop:NoSuch@1.0-: no message 'NoSuch'"),
        ({"faults": ["drop:TankLevel@1-"], "realtime": True}, r"faults are virtual time only"),
        ({"realtime": True, "bus": "hilbench"}, r"bus hilbench is the virtual-time bus"),
    ],
)
def test_bad_start_is_one_clear_error(bench, fields, match):
    with pytest.raises(ConfigError, match=match):
        bench.start(**fields)
    bench.start()  # the bench is usable after a bad start
    bench.advance(0.02)
    assert bench.state == "RUN"


def test_stop_is_idempotent_and_a_stopped_bench_says_so(tmp_path):
    bench = Bench(tmp_path)
    bench.start()
    bench.advance(0.1)
    bench.stop()
    bench.stop()
    with pytest.raises(ConfigError, match=r"the bench is stopped: call bench.start"):
        bench.advance(0.1)
    assert bench.log.stat().st_size > 0


# -- real time (python-can's virtual bus; short, nothing timed) -----------------------------


@pytest.mark.slow
def test_real_time_on_a_named_virtual_bus(bench):
    bench.start(realtime=True, bus="virtual:bench-fixture-rt")
    status = bench.expect("EcuStatus", within=1.0, State="RUN")
    assert status.t >= 0.0
    bench.set_setpoint(0.5)
    frame = bench.expect("LevelSetpoint", within=1.0, Setpoint=0.5, Mode="AUTO")
    assert bench.setpoint_time is not None and frame.t >= 0.0
    bench.expect("TankLevel", within=1.0, Level=lambda h: h > 0.0)
    assert bench.state == "RUN"
    names = {t.name for t in threading.enumerate()}
    assert {"bench-tester", "bench-plant", "bench-ecu"} <= names
    bench.stop()
    names = {t.name for t in threading.enumerate()}
    assert not names & {"bench-tester", "bench-plant", "bench-ecu"}
    assert bench.log.read_text().count("\n") > 0
