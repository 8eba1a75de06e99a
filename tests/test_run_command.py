"""``hilbench run``: the same step test in virtual time and in real time."""

from __future__ import annotations

import json

import can
import cantools
import pytest
from conftest import DBC

from hilbench.cli import main
from hilbench.scenario import Scenario, run_scenario


def _json(path):
    return json.loads(path.read_text())["runs"][0]


#: A comparison with virtual time assumes every control cycle used the sample of its own
#: cycle, as in virtual time. When the host wakes the plant late, the ECU acts on the
#: previous sample (a stale command, counted from the traffic). One stale command near the
#: peak moved the overshoot by about a point here, so the comparison needs none; on a
#: shared 2-core machine the host sometimes falls behind, and the run is tried again.
MAX_STALE = 0


def _realtime(args, out, tries=4):
    """Run the real-time leg until no command was stale (up to ``tries`` times); skip,
    saying why, if the host never kept up. The bounds are then checked."""
    fewest = None
    for i in range(tries):
        assert main([*args, "--realtime", "--out", str(out / f"try{i}")]) == 0
        row = _json(out / f"try{i}" / "run.json")
        t = row["timing"]
        stale = t["stale_commands"] / max(t["sensor_to_actuator_latency_us"]["n"], 1)
        if stale <= MAX_STALE:
            row["_dir"] = str(out / f"try{i}")
            return row
        fewest = stale if fewest is None else min(fewest, stale)
    pytest.skip(f"host too busy for a real-time comparison: {100 * fewest:.1f} % of the ECU's "
                f"commands came from a stale sample in the best of {tries} tries")


def test_virtual_run_equals_run_scenario(tmp_path):
    assert main(["run", "--out", str(tmp_path), "--duration", "2"]) == 0
    row = _json(tmp_path / "run.json")
    expected = run_scenario(
        Scenario("x", kp=12, ki=15, kd=3, ecu_period_s=0.01, ecu_phase_s=0.001,
                 level_period_s=0.01, speed_period_s=0.01, duration_s=2.0),
        tmp_path / "again.log",
    )
    assert row["bench"] == expected.bench.figures()
    assert (tmp_path / row["log"]).read_bytes() == (tmp_path / "again.log").read_bytes()


def test_realtime_run_agrees_with_virtual_and_reports_timing(tmp_path, capsys):
    """Real seconds: about 3 s. Bounds from the issue: 1.5 points, 10 %."""
    args = ["run", "--duration", "2.2", "--step-at", "0.3"]
    assert main([*args, "--out", str(tmp_path / "v")]) == 0
    virtual = _json(tmp_path / "v" / "run.json")
    real = _realtime(args, tmp_path / "r")
    detail = (real["bench"], virtual["bench"], real["timing"]["runners"])
    assert abs(real["bench"]["overshoot_pct"] - virtual["bench"]["overshoot_pct"]) <= 1.5, detail
    assert real["bench"]["settling_time_s"] == pytest.approx(virtual["bench"]["settling_time_s"],
                                                             rel=0.10)
    t = real["timing"]
    assert t["frames_lost"] == {} and t["ecu_overruns"] == 0
    assert t["sensor_to_actuator_latency_us"]["n"] > 200
    # The ECU runs 1 ms after the sample: latency about 1 ms less the plant's own lateness.
    assert 200 < t["sensor_to_actuator_latency_us"]["p50"] < 1500
    assert set(t["runners"]) == {"tester", "plant", "ecu"}
    # The log is a candump log with wall-clock stamps; every frame decodes with the DBC.
    db = cantools.database.load_file(str(DBC))
    from pathlib import Path

    with can.LogReader(str(Path(real["_dir"]) / real["log"])) as reader:
        n = sum(1 for msg in reader if db.decode_message(msg.arbitration_id, msg.data) is not None)
    assert n == sum(real["frames"].values())
    out = capsys.readouterr().out
    assert "real time on virtual:hilbench-rt" in out and "sensor-to-actuator latency" in out


@pytest.mark.parametrize("bus,says", [
    ("kvasr:0", "unknown interface 'kvasr'"),
    ("hilbench", "virtual-time bus"),
    ("socketcan:hb-nonexistent", "cannot open bus socketcan:hb-nonexistent"),
])
def test_bad_realtime_bus_is_one_line(bus, says, tmp_path, capsys):
    assert main(["run", "--realtime", "--bus", bus, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


@pytest.fixture
def remote_server():
    """python-can-remote's server on a free loopback port (nothing listens beyond 127.0.0.1)."""
    import socket
    import subprocess
    import sys
    import time

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", "remote-test",
                             "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        for _ in range(100):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
        yield f"remote:ws://127.0.0.1:{port}/"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_ecu_and_plant_as_processes_over_a_remote_bus(tmp_path, remote_server):
    """python -m plant_sim and python -m firmware_sim, each its own process, through
    python-can-remote on loopback: one step, the same bounds against virtual time."""
    args = ["run", "--duration", "2.2", "--step-at", "0.3"]
    assert main([*args, "--out", str(tmp_path / "v")]) == 0
    virtual = _json(tmp_path / "v" / "run.json")
    real = _realtime([*args, "--bus", remote_server], tmp_path / "r")
    assert real["timing"]["bench_from"] == "bus"  # the plant's truth is in its own process
    detail = (real["bus"], virtual["bus"], real["timing"]["runners"])
    assert abs(real["bus"]["overshoot_pct"] - virtual["bus"]["overshoot_pct"]) <= 1.5, detail
    assert real["bus"]["settling_time_s"] == pytest.approx(virtual["bus"]["settling_time_s"],
                                                           rel=0.10)
    assert real["ecu"]["control_cycles"] > 150 and real["plant"]["voltage_frames"] > 150
    assert real["ecu"]["rejected"] == {} and real["plant"]["rejected"] == {}
    assert real["timing"]["frames_lost"] == {}
