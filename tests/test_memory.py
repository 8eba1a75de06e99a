"""A run's memory grows only by the signal it measures, not by its frames or steps.

The oracle is what a run must keep: per probe instant (1 ms) of the true level its value
(one float64; its time is computed when asked for), per level frame (10 ms) its time and
its payload (16 bytes), counted against what Python allocated (``tracemalloc``'s peak)
through two runs of different lengths. Before, every frame's id and every level payload
stayed as an object, the true level as one numpy array per plant step, and the metrics
copied the series several times: about 115 bytes per probe instant, against the 20
allowed here."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import hilbench.metrics
from hilbench.scenario import Scenario, run_scenario

#: bytes per 1 ms probe instant: 8 kept, 1.6 for the bus level (and 4 while it is
#: decoded), the rest for the arrays' growth (an ``array`` over-allocates by an eighth, and
#: may copy when it grows). Measured: 13.5.
PER_PROBE_BYTES = 20


def _peak(tmp_path, duration_s: float) -> int:
    scenario = Scenario().with_settings([("run.duration_s", duration_s)])
    tracemalloc.start()
    try:
        result = run_scenario(scenario, tmp_path / f"{duration_s:g}.log")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    # The whole 1 ms grid was kept, and its times are the step's grid.
    n = round(duration_s / 1e-3) + 1
    assert result.level_m.size == n
    np.testing.assert_allclose(result.t, np.arange(n) * 1e-3, atol=1e-9)
    return peak


@pytest.mark.slow
def test_memory_grows_by_the_measured_signal_only(tmp_path, monkeypatch):
    # Small blocks for the metrics' work arrays (65,536 samples in use), so that both runs
    # are many blocks long and those arrays are of one size in both: the difference is
    # then what the runs keep.
    monkeypatch.setattr(hilbench.metrics, "_BLOCK", 1 << 10, raising=False)
    short, long = 5.0, 25.0
    growth = _peak(tmp_path, long) - _peak(tmp_path, short)
    probes = (long - short) / 1e-3
    assert growth < PER_PROBE_BYTES * probes, f"{growth / probes:.1f} bytes per probe instant"
