"""The operator tools still run: a smoke run of the benchmark (nothing is timed here)."""

from __future__ import annotations

import importlib.util
import sys

from conftest import ROOT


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
            assert any(line.split()[:2] == [row, interface] for line in text.splitlines()), (row, interface)
    assert "overhead hilbench, ECU 1 ms" in text
    assert out_json.stat().st_size > 0
