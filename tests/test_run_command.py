"""``hilbench run``: the same step test in virtual time and in real time."""

from __future__ import annotations

import json

import can
import cantools
import pytest

from conftest import DBC, STEP_AT, realtime_run, run_json
from firmware_sim import EcuConfig
from hilbench.cli import main
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import RunConfig
from plant_sim import SensorConfig


def test_virtual_run_equals_run_scenario(tmp_path):
    assert main(["run", "--out", str(tmp_path), "--duration", "2"]) == 0
    row = run_json(tmp_path / "run.json")
    expected = run_scenario(
        Scenario(
            name="x",
            run=RunConfig(duration_s=2.0),
            ecu=EcuConfig(kp=12, ki=15, kd=3, period_s=0.01, phase_s=0.001),
            sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
        ),
        tmp_path / "again.log",
    )
    assert row["bench"] == expected.bench.figures()
    assert (tmp_path / row["log"]).read_bytes() == (tmp_path / "again.log").read_bytes()


@pytest.mark.slow
def test_realtime_run_agrees_with_virtual_and_reports_timing(tmp_path, capsys):
    """Real seconds: about 3 s. Bounds from the issue: 1.5 points, 10 %."""
    args = ["run", "--duration", "2.2", "--step-at", STEP_AT]
    assert main([*args, "--out", str(tmp_path / "v")]) == 0
    virtual = run_json(tmp_path / "v" / "run.json")
    real = realtime_run(args, tmp_path / "r")
    detail = (real["bench"], virtual["bench"], real["timing"]["runners"])
    assert abs(real["bench"]["overshoot_pct"] - virtual["bench"]["overshoot_pct"]) <= 1.5, detail
    assert real["bench"]["settling_time_s"] == pytest.approx(
        virtual["bench"]["settling_time_s"], rel=0.10
    )
    t = real["timing"]
    assert t["frames_lost"] == {}  # (no ECU overrun either: realtime_run retries until none)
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


@pytest.mark.parametrize(
    "bus,says",
    [
        ("kvasr:0", "unknown interface 'kvasr'"),
        ("hilbench", "virtual-time bus"),
        ("socketcan:hb-nonexistent", "cannot open bus socketcan:hb-nonexistent"),
    ],
)
def test_bad_realtime_bus_is_one_line(bus, says, tmp_path, capsys):
    assert main(["run", "--realtime", "--bus", bus, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


@pytest.mark.parametrize(
    "args,says",
    [
        (["--attach"], "--attach joins nodes running against the clock: add --realtime"),
        (["--attach", "--realtime"], "--attach: name the bus the nodes run on with --bus SPEC"),
        (
            ["--attach", "--realtime", "--bus", "virtual:x"],
            "python-can's virtual bus, which only this process sees",
        ),
    ],
)
def test_attach_without_what_it_needs_is_one_line(args, says, tmp_path, capsys):
    assert main(["run", *args, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]


def test_run_shows_the_analytic_prediction_beside_the_bench(tmp_path, capsys):
    """hilbench run prints and stores hilbench.predict's metrics where the loop is linear,
    and says why not where it is not (here a 0-24 V supply clips the derivative kick)."""
    assert main(["run", "--duration", "3", "--out", str(tmp_path / "a")]) == 0
    assert "  prediction   rise" in capsys.readouterr().out
    row = json.loads((tmp_path / "a" / "run.json").read_text())["runs"][0]
    assert row["prediction_reason"] is None
    assert abs(row["prediction"]["overshoot_pct"] - row["bench"]["overshoot_pct"]) < 0.2
    assert main(["run", "--duration", "3", "--supply", "0,24", "--out", str(tmp_path / "b")]) == 0
    assert "prediction: none (a 0-24 V supply clips" in capsys.readouterr().out
    row = json.loads((tmp_path / "b" / "run.json").read_text())["runs"][0]
    assert row["prediction"] is None and "supply clips" in row["prediction_reason"]


@pytest.mark.slow
def test_a_run_that_drains_back_to_its_start_reports_no_step_figures(tmp_path, capsys):
    """The level frames stop 0.1 s after the step for good: the ECU goes to FAILSAFE and
    holds 0 V, and the tank drains back to the empty start (the level ends within 1e-20 m
    of 0). Rise, settling and overshoot of a step that ends where it began do not exist:
    None in the JSON with the reason beside them, "none (...)" in the report, and the
    criteria that need them fail saying so (before: overshoot ~1e260 %, rise 0.000 s)."""
    args = ["run", "--fault", "drop:TankLevel@step+0.1-", "--duration", "30"]
    assert main([*args, "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    row = run_json(tmp_path / "run.json")
    bench = row["bench"]
    assert abs(bench["steady_state"]) < 1e-20
    assert bench["rise_time_s"] is None and bench["settling_time_s"] is None
    assert bench["overshoot_pct"] is None
    reasons = row["undefined"]["bench"]
    assert set(reasons) == {"rise_time_s", "settling_time_s", "overshoot_pct"}
    assert all("returned to where it started" in why for why in reasons.values())
    assert set(row["undefined"]["criteria"]) == {"settling_time_s", "overshoot_pct"}
    assert row["criteria_detail"]["bench"] == dict.fromkeys(
        ("settling_time_s", "overshoot_pct", "steady_state_error"), False
    )
    plant = next(line for line in out.splitlines() if "plant level" in line)
    assert "rise none  settling none  overshoot none" in plant
    assert "rise, settling, overshoot: none (the response returned to where it started" in out
    assert "settling_time_s, overshoot_pct: no figure, the response returned" in out
    # The bus level stopped with the frames, in the rise: it has all its figures.
    assert "bus" not in row["undefined"]
