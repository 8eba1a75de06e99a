"""The fault matrix (``hilbench.fault_matrix``): every paper controller under every fault.

Oracles: the deadlines the issue states (5 DBC cycle times for a timeout, 5 good frames to
recover, 2 s stuck at half of 24 V, one period for high-high, the model check's time),
checked against the DBC's cycle times by hand; the frame counts a window must hit, by hand
(a 0.5 s window of a 10 ms message is 50 frames); the true level from the plant's probe,
against the 3 m tank. About 8 s for the file (60 runs, 0.35 to 4 s of virtual time each).
"""

from __future__ import annotations

import json

import pytest

from firmware_sim import EcuState
from hilbench.fault_matrix import (
    BASE,
    CASES,
    CONTROLLERS,
    TANK_HEIGHT_M,
    Cell,
    markdown_table,
    run_matrix,
    scenario_for,
    thresholds,
    write_matrix_json,
)

pytestmark = pytest.mark.slow  # processes, real time or whole scenarios

ALL = [(case, c) for case in CASES for c in CONTROLLERS]


@pytest.fixture(scope="module")
def cells() -> dict[tuple[str, str], Cell]:
    return {(c.case.key, c.controller): c for c in run_matrix()}


def _id(pair):
    return f"{pair[0].key}/{pair[1].name}"


def test_thresholds_are_the_issues_deadlines():
    """5 x TankLevel's 10 ms, 5 x LevelSetpoint's 100 ms, 2 s stuck at 0.5 x 24 V, the model
    check at 0.2 m for 0.1 s, high-high at 1.9 m."""
    th = thresholds(scenario_for(CONTROLLERS[0], CASES[0]))
    assert th.period_s == pytest.approx(0.01)
    assert th.level_timeout_s == pytest.approx(0.05)
    assert th.setpoint_timeout_s == pytest.approx(0.5)
    assert th.recovery_frames == 5
    assert th.stuck_time_s == pytest.approx(2.0) and th.stuck_voltage_v == pytest.approx(12.0)
    assert th.high_high_m == BASE["ecu.monitors.high_high_m"] == 1.9
    assert th.model_tolerance_m == pytest.approx(0.2) and th.model_time_s == pytest.approx(0.1)


@pytest.mark.parametrize("pair", ALL, ids=_id)
def test_expected_state_within_the_deadline(cells, pair):
    case, controller = pair
    cell = cells[(case.key, controller.name)]
    assert cell.ok, (cell.reaction_s, cell.deadline_s, cell.recovery_s, cell.recovery_deadline_s)
    if case.kind == "model":
        # Frozen in the rise: the true level always moves on, and the model check latches
        # (the stuck monitor, 2 s at 12 V, would come far too late for this tank).
        assert cell.reachable and cell.report["latched_to_end"]
        assert cell.result is not None and set(cell.result.ecu["faults"]) == {"LEVEL_MODEL"}
    if case.kind == "high_high":
        r = cell.result
        assert r is not None
        assert cell.reachable == bool(r.bus_level_m.max() >= 1.9)
        if cell.reachable:
            assert cell.report["latched_to_end"]
    if cell.deadline_s is not None and cell.reachable:
        assert cell.reaction_s is not None and cell.reaction_s >= 0


@pytest.mark.parametrize("pair", ALL, ids=_id)
def test_the_tank_never_overflows(cells, pair):
    case, controller = pair
    cell = cells[(case.key, controller.name)]
    assert cell.result is not None and cell.result.level_m.size > 0
    assert cell.peak_m <= TANK_HEIGHT_M


@pytest.mark.parametrize("pair", ALL, ids=_id)
def test_the_bench_reports_what_happened(cells, pair):
    case, controller = pair
    cell = cells[(case.key, controller.name)]
    r = cell.report
    assert cell.result is not None
    step = cell.result.step_time_s
    window = 50  # a 0.5 s window of a 10 ms message or ECU cycle
    faults = r["faults"]
    if case.faults:
        assert len(faults) == 1 and faults[0]["fault"] == case.faults[0]
    if case.key == "drop-level":
        assert faults[0]["dropped"] == window
    elif case.key == "counter-level":
        assert faults[0]["corrupted"] == window == r["ecu_rejected"]["TankLevel:repeated"]
    elif case.key == "crc-level":
        assert faults[0]["corrupted"] == window == r["ecu_rejected"]["TankLevel:wrong_crc"]
    elif case.key == "silence-plant":
        assert faults[0]["down_at_s"] == [pytest.approx(step + 0.1)]
        assert faults[0]["up_at_s"] == [pytest.approx(step + 0.6)]
    elif case.key == "freeze-level":
        assert faults[0]["frozen_samples"] > 0
    elif case.key == "drop-setpoint":
        assert faults[0]["dropped"] == 9  # 100 ms frames at 0.1 .. 0.9 s
        assert cell.states_in_window <= {EcuState.RUN, EcuState.DEGRADED}
    elif case.kind == "setpoint_range":
        # The step frame and one every 100 ms within 0.35 s: 4, each refused and counted.
        assert r["setpoint_frames"] == 4 == r["ecu_rejected"]["LevelSetpoint:setpoint_range"]
        assert r["ecu_faults"]["SETPOINT_RANGE"] == 4
        assert cell.states_in_window == {EcuState.RUN}
    elif case.key == "send-error-ecu":
        # Four frames per 10 ms cycle (MotorVoltage and the three status frames), all lost.
        assert r["ecu_cycles_in_window"] == window
        assert r["send_errors"] == faults[0]["send_errors"] == 4 * window
        assert r["MotorVoltage_in_window"] == r["EcuStatus_in_window"] == 0
    elif case.key == "silence-ecu":
        # The ECU's first deadline at or after the start: its schedule is 1 ms + k x 10 ms.
        assert faults[0]["down_at_s"] == [pytest.approx(step + 0.101)]
        assert faults[0]["up_at_s"] == [pytest.approx(step + 0.6)]
        assert r["MotorVoltage_in_window"] == 0
    elif case.key == "crc-voltage":
        assert faults[0]["corrupted"] == window == r["plant_rejected"]["wrong_crc"]
        assert r["MotorVoltage_in_window"] == window
        assert cell.states_in_window == {EcuState.RUN}
    if case.kind == "level_loss":
        assert cell.states_in_window <= {EcuState.RUN, EcuState.FAILSAFE}
    # The pump driver's watchdog: the ECU's last frame before the fault is that of its cycle
    # at 1 ms + k x 10 ms just before step + 0.1 s, i.e. step + 0.091 s; 50 ms later the
    # driver applies 0 V, once. A crashed plant node accepts no frame either: a node gets
    # its frames when it is stepped, the plant at its 10 ms samples, so the ECU's frame of
    # step + 0.091 s comes at step + 0.1 s, when the plant is already down; its last is that
    # of step + 0.081 s. Elsewhere the frames keep coming and the driver never fires.
    off = r["pump_off_at_s"]
    if case.key in ("send-error-ecu", "silence-ecu", "crc-voltage"):
        assert off == [pytest.approx(0.091 + BASE["actuator.timeout_s"])]
    elif case.key == "silence-plant":
        assert off == [pytest.approx(0.081 + BASE["actuator.timeout_s"])]
    else:
        assert off == []


def test_the_table_has_a_row_per_fault(cells):
    table = markdown_table(list(cells.values())).splitlines()
    assert len(table) == 2 + len(CASES)
    assert all(row.count("|") == 8 for row in table)
    assert not any("nan" in row for row in table)


def test_json_has_every_cell_with_its_times_and_verdict(cells, tmp_path):
    """``hilbench fault-matrix --json``'s file: every controller under every case, each
    cell's measured times as the cell has them, and its verdict judged here from them."""
    path = tmp_path / "out" / "fault-matrix.json"
    write_matrix_json(list(cells.values()), path)
    data = json.loads(path.read_text())
    table = data["fault_matrix"]
    assert table["controllers"] == [c.name for c in CONTROLLERS]
    assert [f["fault"] for f in table["faults"]] == [c.key for c in CASES]
    assert data["settings"]["base"]["ecu.period_s"] == BASE["ecu.period_s"]
    assert len(table["cells"]) == len(ALL)
    for d in table["cells"]:
        cell = cells[(d["fault"], d["controller"])]
        assert (d["reaction_s"], d["deadline_s"]) == (cell.reaction_s, cell.deadline_s)
        assert d["recovery_s"] == cell.recovery_s and d["peak_m"] == cell.peak_m
        late = (
            d["deadline_s"] is not None
            and d["reachable"]
            and (d["reaction_s"] is None or d["reaction_s"] > d["deadline_s"] + 1e-9)
        )
        unrecovered = d["recovery_deadline_s"] is not None and (
            d["recovery_s"] is None or d["recovery_s"] > d["recovery_deadline_s"] + 1e-9
        )
        failed = late or unrecovered or d["peak_m"] > TANK_HEIGHT_M
        expect = "fail" if failed else ("pass" if d["reachable"] else "not reachable")
        assert d["verdict"] == expect, d
        assert set(d["states_in_window"]) <= {s.name for s in EcuState}


def test_a_late_reaction_is_a_failed_cell_that_says_by_how_much():
    # A stand-in cell (no run: the test is about the verdict and its words): FAILSAFE came
    # 70 ms after the fault, the deadline was 60 ms; recovered in 40 ms of 60 ms.
    case = CASES[0]
    cell = Cell("PID 12/15/3", case, 0.06, 0.07, recovery_deadline_s=0.06, recovery_s=0.04)
    cell.peak_m = 1.0
    assert not cell.ok and cell.verdict == "fail"
    d = cell.to_dict()
    assert d["verdict"] == "fail" and d["fault"] == "drop-level"
    assert "reaction 70 ms (deadline 60 ms)" in d["did"]
    assert "recovery 40 ms (deadline 60 ms)" in d["did"]
    never = Cell("PID 12/15/3", case, 0.06, None)
    never.peak_m = 1.0
    assert never.verdict == "fail" and "reaction never" in never.did()
