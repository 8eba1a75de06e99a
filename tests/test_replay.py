"""``hilbench replay``: a run's recorded ECU inputs into the ECU reproduce its output.

Oracles: the two logs read back with python-can's own reader (not ``hilbench.logs``) and
compared frame by frame; frame counts and instants computed by hand from the periods;
the ECU's state decoded by cantools."""

from __future__ import annotations

import can
import cantools
import pytest

from conftest import DBC
from firmware_sim import EcuConfig
from hilbench.cli import main
from hilbench.logs import read_log
from hilbench.replay import Player, replay, us_grid_ns
from hilbench.scenario import Scenario, run_scenario, scenario_database
from hilbench.settings import RunConfig
from hilbench.wire import WireConfig
from plant_sim import SensorConfig

ECU_IDS = {0x100, 0x300, 0x301, 0x302}  # MotorVoltage, EcuStatus, EcuPidTerms1, EcuPidTerms2
MOTOR_VOLTAGE = 0x100


def ecu_frames(path):
    """(time stamp to the us, id, data) of every ECU frame, by python-can's reader."""
    with can.LogReader(str(path)) as reader:
        return [
            (round(m.timestamp * 1e6), m.arbitration_id, bytes(m.data))
            for m in reader
            if m.arbitration_id in ECU_IDS
        ]


def by_id(frames):
    """The frames of each id in order (bus order across ids may differ at one instant)."""
    out = {}
    for f in frames:
        out.setdefault(f[1], []).append(f)
    return out


def paper(period, phase, **kw):
    return Scenario(
        name="PID 12/15/3",
        run=RunConfig(step_at_s=0.5, duration_s=1.0),
        ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=period, phase_s=phase),
        sensors=SensorConfig(level_period_s=period, speed_period_s=period),
        **kw,
    )


def record_and_replay(tmp_path, scenario, replay_scenario=None):
    run = run_scenario(scenario, tmp_path / "run.log")
    db = scenario_database(scenario)
    result = replay(read_log(run.log, db), replay_scenario or scenario, tmp_path / "replay.log")
    return run, result


def test_player_instants_are_on_the_nodes_ns_grid():
    # A log's 1.001000 is the ECU's deadline round(1.001e9) ns, as the same float.
    assert us_grid_ns(1.001) == 1_001_000_000
    assert us_grid_ns(0.0010004) == 1_000_000  # the log's microsecond resolution
    msg = can.Message(timestamp=1.001, arbitration_id=0x110, data=bytes(8), is_extended_id=False)
    player = Player([(us_grid_ns(1.001), msg), (us_grid_ns(0.5), msg)])
    assert player.next_deadline() == 500_000_000 * 1e-9
    assert player.step(0.5, []) and player.next_deadline() == 1_001_000_000 * 1e-9
    out = player.step(1_001_000_000 * 1e-9, [])
    assert [m.timestamp for m in out] == [1_001_000_000 * 1e-9]
    assert player.next_deadline() == float("inf")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("period", "phase", "motor_frames"),
    [
        (0.001, 0.0, 1501),  # the paper preset: t = 0, 1 ms, ..., 1.5 s
        (0.01, 0.001, 150),  # a 10 ms ECU 1 ms after the sensors: 0.001, 0.011, ..., 1.491 s
    ],
)
def test_replay_reproduces_the_runs_ecu_frames_exactly(tmp_path, period, phase, motor_frames):
    run, result = record_and_replay(tmp_path, paper(period, phase))
    original, replayed = ecu_frames(run.log), ecu_frames(result.log)
    assert len(by_id(original)[MOTOR_VOLTAGE]) == motor_frames
    assert by_id(replayed) == by_id(original)  # every byte, every time stamp
    assert result.note is None
    # The ECU's inputs are in the replay's log as recorded, and nothing else is in it.
    with can.LogReader(str(result.log)) as reader:
        ids = {m.arbitration_id for m in reader}
    assert ids == ECU_IDS | {0x110, 0x120, 0x200}


def test_replay_with_a_latency_wire_is_exact(tmp_path):
    """The ECU's frames reach the log 2 ms after it sends them, in the run and in the replay
    (the wire of the run's settings behind the ECU): sent at 0.001 + k 0.01 s, logged by
    1.5 s only if sent by 1.498 s: k = 0..149."""
    run, result = record_and_replay(
        tmp_path, paper(0.01, 0.001, wire=WireConfig(bitrate=None, latency_s=0.002))
    )
    original = by_id(ecu_frames(run.log))
    assert [t for t, _, _ in original[MOTOR_VOLTAGE]] == [3000 + 10_000 * k for k in range(150)]
    assert by_id(ecu_frames(result.log)) == original
    assert result.note is None


def test_replay_of_a_drop_fault_fails_safe_at_the_same_instant(tmp_path):
    """drop:TankLevel@1-1.5 drops the level frames of [1, 1.5): the last one the ECU gets is
    0.99 s, accepted at its 0.991 s step; the level timeout is 5 cycles of 10 ms, exceeded
    first at the step with now - 0.991 > 0.05: 1.051 s. The log carries the gap; the replayed
    ECU (no fault injected) sees the same gap."""
    scenario = paper(0.01, 0.001, faults=("drop:TankLevel@1-1.5",))
    run, result = record_and_replay(tmp_path, scenario)
    db = cantools.database.load_file(str(DBC))
    status = db.get_message_by_name("EcuStatus")

    def first_failsafe(path):
        with can.LogReader(str(path)) as reader:
            for m in reader:
                if (
                    m.arbitration_id == status.frame_id
                    and str(status.decode(m.data)["State"]) == "FAILSAFE"
                ):
                    return round(m.timestamp * 1e6)
        return None

    assert first_failsafe(run.log) == 1_051_000
    assert first_failsafe(result.log) == 1_051_000
    assert by_id(ecu_frames(result.log)) == by_id(ecu_frames(run.log))
    assert result.ecu.counters.faults.get("LEVEL_TIMEOUT", 0) >= 1


@pytest.mark.slow
def test_replay_with_a_changed_ecu_diverges_at_the_first_cycle_after_the_step(tmp_path, capsys):
    """Kd 3 -> 2: the same until the step (error 0, every term 0); at the first control
    cycle after the step (0.5 s, the paper preset's ECU steps with the tester) the ideal
    derivative's kick is Kd * 1 m / 1 ms: 3000 V against 2000 V, plus Kp e = 12 V and the
    first rectangle of the integral, Ki e T = 0.015 V."""
    run_scenario(paper(0.001, 0.0), tmp_path / "run.log")
    args = [
        "replay",
        str(tmp_path / "run.log"),
        "--out",
        str(tmp_path / "r"),
        "--ecu-period",
        "0.001",
        "--ecu-phase",
        "0",
        "--kd",
        "2",
    ]
    assert main(args) == 1
    out = capsys.readouterr().out
    assert "Voltage: first divergence at t = 0.500000 s (A 3012.015, B 2012.015)" in out
    assert "different: " in out and "MotorVoltage.Voltage" in out
    assert main(args[:-2]) == 0  # with the run's own gains: the same
    assert "verdict: same" in capsys.readouterr().out


def test_replay_with_jitter_keeps_the_values_not_the_times(tmp_path):
    """Jitter on the wire: the log rounds delivery times to the us, and the replay's ECU
    frames skip the wire (no wire options). What holds here: every ECU frame's bytes, and
    each replayed time is at most the wire's largest delay (latency + jitter + waiting +
    one frame) before the recorded one. Exact times cannot be (see hilbench.replay)."""
    wire = WireConfig(bitrate=500_000, latency_s=0.0005, jitter_s=0.002, seed=3)
    run, result = record_and_replay(tmp_path, paper(0.01, 0.001, wire=wire), paper(0.01, 0.001))
    original, replayed = by_id(ecu_frames(run.log)), by_id(ecu_frames(result.log))
    bound_us = 500 + 2000 + run.wire["max_wait_us"] + 270  # 135 bits at 500 kbit/s
    for frame_id, frames in original.items():
        mine = replayed[frame_id][: len(frames)]  # the replay also logs what the wire still held
        assert [d for _, _, d in mine] == [d for _, _, d in frames]
        assert all(0 < t0 - t1 <= bound_us for (t0, _, _), (t1, _, _) in zip(frames, mine))


def test_replay_bad_input_is_one_line(tmp_path, capsys):
    log = tmp_path / "x.log"
    log.write_text("(0.000000) vcan0 7FF#00\n")
    assert main(["replay", str(log), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no frame the ECU receives" in err
    assert main(["replay", str(tmp_path / "none.log")]) == 2
    assert "no such log file" in capsys.readouterr().err


EPOCH_US = 1_700_000_000 * 1_000_000  # a candump -L capture's stamps: s since 1970


def _restamped(src, dst, change):
    """``src``'s lines with each stamp ``t`` (s) rewritten as ``change(t)`` (text)."""
    out = []
    for line in src.read_text().splitlines():
        t = float(line[1 : line.index(")")])
        out.append(f"({change(t)}){line[line.index(')') + 1 :]}\n")
    dst.write_text("".join(out))
    return dst


@pytest.mark.slow
def test_replay_of_an_epoch_capture_runs_from_its_first_second(tmp_path, capsys):
    """The run's log on an epoch time base (1.7e9 s added, to the us): the replay runs the
    1.5 s the log spans, not 1.7e9 s, and its log is on the same base: every ECU frame's
    bytes and stamp are the run's plus the offset (python-can's reader as the oracle)."""
    run = run_scenario(paper(0.01, 0.001), tmp_path / "run.log")

    def epoch(t):
        us = EPOCH_US + round(t * 1e6)
        return f"{us // 1_000_000}.{us % 1_000_000:06d}"

    capture = _restamped(run.log, tmp_path / "capture.log", epoch)
    out = tmp_path / "again"
    assert (
        main(
            [
                "replay",
                str(capture),
                "--ecu-period",
                "0.01",
                "--ecu-phase",
                "0.001",
                "--sensor-period",
                "0.01",
                "--duration",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "from t = 1700000000.000000 s up to t = 1700000001.500000 s" in text
    assert "verdict: same" in text
    shifted = [(EPOCH_US + t, i, d) for t, i, d in ecu_frames(run.log)]
    assert by_id(ecu_frames(out / "replay.log")) == by_id(shifted)


@pytest.mark.parametrize(
    ("change", "line", "says"),
    [
        # the 200th line (about 0.28 s) 0.2 s back
        (lambda t, n: t - 0.2 if n >= 200 else t, 200, "time goes backwards"),
        # a stamp 1e12 s ahead: the bench would run 1e12 s of ECU steps
        (lambda t, n: 1e12 if n == 300 else t, 300, "s after the frame before it"),
        (lambda t, n: 1e300 if n == 300 else t, 300, "s after the frame before it"),
    ],
    ids=["back 0.2 s", "1e12 s", "1e300 s"],
)
@pytest.mark.slow
def test_replay_refuses_time_that_goes_back_or_jumps_far_ahead(
    tmp_path, capsys, change, line, says
):
    run = run_scenario(paper(0.01, 0.001), tmp_path / "run.log")
    lines = run.log.read_text().splitlines()
    bad = tmp_path / "bad.log"
    with bad.open("w") as f:
        for n, text in enumerate(lines, 1):
            t = float(text[1 : text.index(")")])
            f.write(f"({change(t, n):f}){text[text.index(')') + 1 :]}\n")
    assert main(["replay", str(bad), "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert f"{bad}: line {line}: " in err and says in err


@pytest.mark.parametrize(
    ("recorded", "option", "written"),
    [("run.asc", [], "replay.asc"), ("run.log", ["--log-format", "blf"], "replay.blf")],
)
def test_replay_writes_its_log_in_the_logs_format_or_the_one_asked(
    tmp_path, capsys, recorded, option, written
):
    """An ASC recording replays into an ASC log (a Vector user's tools read it), and
    ``--log-format`` picks another: read back with python-can's reader, the replay's ECU
    frames are the run's, bytes and times to the us."""
    run = run_scenario(paper(0.01, 0.001), tmp_path / recorded)
    out = tmp_path / "r"
    args = ["replay", str(run.log), "--out", str(out), "--ecu-period", "0.01",
            "--ecu-phase", "0.001", "--sensor-period", "0.01", *option]  # fmt: skip
    assert main(args) == 0, capsys.readouterr().err
    assert f"log: {out / written}" in capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir() if not p.name.startswith(".")) == [written]
    assert by_id(ecu_frames(out / written)) == by_id(ecu_frames(run.log))
