"""The operator tools still run: a smoke run of the benchmark (nothing is timed here)."""

from __future__ import annotations

import importlib.util
import json
import sys

import pytest

from conftest import ROOT

pytestmark = pytest.mark.slow  # processes, real time or whole scenarios


def _load(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_benchmark_runs_and_reports_every_row(tmp_path, capsys):
    bench = _load("hilbench_benchmark", ROOT / "tools" / "benchmark.py")
    out_json = tmp_path / "b.json"
    assert bench.main(["--quick", "--duration", "0.1", "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    for row in ("harness", "bare", "minimal"):
        for interface in ("hilbench", "virtual"):
            assert any(line.split()[:2] == [row, interface] for line in text.splitlines()), (
                row,
                interface,
            )
    assert "overhead hilbench, ECU 1 ms" in text
    assert out_json.stat().st_size > 0


def _timing(args, cwd):
    """``tools/timing.py ARGS`` as a user runs it: (exit status, stdout, stderr)."""
    import subprocess

    proc = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "timing.py"), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    return proc.returncode, proc.stdout, proc.stderr


def test_timing_runs_and_writes_every_figure(tmp_path):
    """One tiny real-time run (about 2 s: 0.3 s + 0.5 s and up to 1 s to the aligned start);
    only that the figures are there and are numbers, nothing about their size."""
    import json

    status, out, err = _timing(
        [
            "--duration",
            "0.5",
            "--rates",
            "100",
            "--buses",
            "virtual",
            "--out",
            "logs",
            "--json",
            "out.json",
        ],
        tmp_path,
    )
    assert status == 0, err
    assert any(line.startswith("| virtual | 100 Hz |") for line in out.splitlines()), out
    assert "machine: " in out and "met" in out
    data = json.loads((tmp_path / "out.json").read_text())
    (row,) = data["rows"]
    assert (row["bus"], row["rate_hz"], row["error"]) == ("virtual", 100.0, None)
    assert sum(row["frames"].values()) > 0
    assert row["ecu_period_jitter_us"]["n"] > 0 and row["sensor_to_actuator_latency_us"]["n"] > 0
    for key in ("ecu_period_jitter_us", "sensor_to_actuator_latency_us"):
        assert all(isinstance(row[key][q], float) for q in ("p50", "p99", "max")), row[key]
    for key in ("ecu_overruns", "stale_commands", "frames_lost"):
        assert isinstance(row[key], int), (key, row[key])
    assert set(row["runner_lateness_us"]) == {"tester", "plant", "ecu"}
    # the bare loop ran beside it, as its own process, at the run's period
    assert row["bare_loop"]["period_s"] == 0.01 and row["bare_loop"]["steps"] > 0
    assert isinstance(row["bare_loop"]["lateness_us"]["p99"], float)
    assert set(row["lateness_over_bare_loop"]) == {"tester", "plant", "ecu"}
    assert any(
        line.startswith("| virtual | 100 Hz | sleep | bare loop |") for line in out.splitlines()
    )
    assert {t["met"] for t in data["targets"]} <= {True, False, None}
    assert (tmp_path / "logs" / "virtual-100hz-sleep.log").stat().st_size > 0


def test_timing_bad_option_is_one_line_and_exit_2(tmp_path):
    for args, option in [
        (["--rates", "abc"], "--rates"),
        (["--buses", "nosuch"], "--buses"),
        (["--memory", "--buses", "virtual,remote"], "--buses"),
        (["--wait", "busy"], "--wait"),
        (["--wait", "hybrid", "--spin", "0.001"], "--spin"),  # not under 1 ms at 1 kHz
        (["--memory", "--buses", "remote", "--wait", "sleep,hybrid"], "--wait"),
    ]:
        status, out, err = _timing(args, tmp_path)
        assert status == 2 and out == "", (args, out, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, err
        assert lines[0].startswith("timing: error: ") and option in lines[0], lines[0]
    assert not any(tmp_path.iterdir())  # nothing ran, nothing written


def test_sweep_benchmark_runs_and_reports(tmp_path, capsys):
    bench = _load("hilbench_sweep_benchmark", ROOT / "tools" / "sweep_benchmark.py")
    out_json = tmp_path / "s.json"
    assert (
        bench.main(["--runs", "50", "--workers", "1", "--duration", "0.2", "--json", str(out_json)])
        == 0
    )
    text = capsys.readouterr().out
    assert "target >= 30 runs/s on 2 workers" not in text  # no 2-worker row was asked for
    (result,) = json.loads(out_json.read_text())["results"]
    assert (result["workers"], result["runs"], result["errors"]) == (1, 50, 0)
    assert [m["done"] for m in result["memory"]] == [12, 50]


def test_log_benchmark_runs(capsys):
    bench = _load("hilbench_log_benchmark", ROOT / "tools" / "log_benchmark.py")
    assert bench.main_(["--duration", "0.2", "--repeat", "1"]) == 0
    text = capsys.readouterr().out
    for row in ("read_log", "hilbench dump", "hilbench metrics"):
        assert f"  {row} " in text, text
