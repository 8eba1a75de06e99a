"""tools/timing.py's ratios to the bare loop and its targets, on hand-made rows (no real time).

Each figure below is worked by hand: a runner's ratio is its lateness statistic over the
bare loop's same statistic in the same run; the target is p99 ratio <= 1.5, per runner,
and a run meets it when every runner does.
"""

from __future__ import annotations

import importlib.util
import sys

import pytest

from conftest import ROOT


@pytest.fixture(scope="module")
def timing():
    sys.path.insert(0, str(ROOT / "tools"))  # timing.py imports benchmark.py beside it
    try:
        spec = importlib.util.spec_from_file_location("hilbench_timing", ROOT / "tools/timing.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules["hilbench_timing"] = module  # dataclasses look their module up there
        spec.loader.exec_module(module)
        yield module
    finally:
        sys.path.remove(str(ROOT / "tools"))
        sys.modules.pop("hilbench_timing", None)


def _lat(p50, p99, mx):
    return {"lateness_us": {"p50": p50, "p99": p99, "max": mx}}


def _row(timing, bus, hz, floor, runners, wait="sleep"):
    return timing.Row(
        bus,
        hz,
        wait,
        floor={} if floor is None else _lat(*floor),
        timing={"runners": {name: _lat(*v) for name, v in runners.items()}},
    )


def test_ratios_are_each_statistic_over_the_bare_loops(timing):
    row = _row(
        timing,
        "virtual",
        100.0,
        (100.0, 300.0, 1500.0),
        {"ecu": (150.0, 450.0, 3000.0), "tester": (50.0, 300.0, 750.0)},
    )
    assert row.floor_lateness() == {"p50": 100.0, "p99": 300.0, "max": 1500.0}
    # tester first (RUNNERS order), whatever order the runners came in
    assert list(row.ratios()) == ["tester", "ecu"]
    assert row.ratios()["ecu"] == {"p50": 1.5, "p99": 1.5, "max": 2.0}
    assert row.ratios()["tester"] == {"p50": 0.5, "p99": 1.0, "max": 0.5}
    no_floor = _row(timing, "virtual", 100.0, None, {"ecu": (150.0, 450.0, 3000.0)})
    assert no_floor.ratios()["ecu"] == {"p50": None, "p99": None, "max": None}
    zero = _row(timing, "virtual", 100.0, (0.0, 0.0, 0.0), {"ecu": (1.0, 2.0, 3.0)})
    assert zero.ratios()["ecu"]["p99"] is None  # a loop that was never late: no ratio


def test_targets_per_runner_and_per_run(timing):
    rows = [
        # 100 Hz: ecu exactly at 1.5x (met), plant 2x (not met)
        _row(
            timing,
            "virtual",
            100.0,
            (100.0, 300.0, 1500.0),
            {"plant": (100.0, 600.0, 900.0), "ecu": (150.0, 450.0, 3000.0)},
        ),
        # 1 kHz hybrid: both under 1.5x
        _row(
            timing,
            "remote",
            1000.0,
            (80.0, 200.0, 900.0),
            {"plant": (80.0, 220.0, 9000.0), "ecu": (90.0, 290.0, 900.0)},
            wait="hybrid",
        ),
        # no bare-loop figure: not measured
        _row(timing, "remote", 100.0, None, {"ecu": (1.0, 2.0, 3.0)}),
    ]
    failed = timing.Row("remote", 1000.0, "sleep", error="boom")
    items = timing.targets([*rows, failed])
    by = {(i["bus"], i["rate_hz"], i["wait"], i["runner"]): i for i in items}
    assert len(items) == 5  # the failed run is not judged
    assert by["virtual", 100.0, "sleep", "ecu"]["ratio"] == 1.5
    assert by["virtual", 100.0, "sleep", "ecu"]["met"] is True
    assert by["virtual", 100.0, "sleep", "plant"]["ratio"] == 2.0
    assert by["virtual", 100.0, "sleep", "plant"]["met"] is False
    assert by["remote", 1000.0, "hybrid", "plant"]["ratio"] == pytest.approx(1.1)
    assert by["remote", 1000.0, "hybrid", "ecu"]["ratio"] == pytest.approx(1.45)
    assert by["remote", 1000.0, "hybrid", "ecu"]["met"] is True
    assert by["remote", 100.0, "sleep", "ecu"]["met"] is None
    lines = timing.target_lines(items)
    assert lines[0].startswith("Targets: each runner's lateness p99 <= 1.5x the bare loop's")
    assert lines[1:] == [
        "- virtual 100 Hz (sleep): plant 2.00x, ecu 1.50x: not met",
        "- remote 100 Hz (sleep): ecu -x: not measured",
        "- remote 1 kHz (hybrid): plant 1.10x, ecu 1.45x: met",
    ]


def test_a_rate_without_a_run_is_not_measured(timing):
    row = _row(timing, "virtual", 100.0, (100.0, 300.0, 1500.0), {"ecu": (1.0, 300.0, 3.0)})
    items = timing.targets([row])
    assert [(i["rate_hz"], i["met"]) for i in items] == [(100.0, True), (1000.0, None)]
    assert timing.target_lines(items)[-1] == "- 1 kHz: not measured (no 1 kHz run)"
