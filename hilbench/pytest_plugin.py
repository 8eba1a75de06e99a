"""The pytest plugin hilbench installs (entry point group ``pytest11``): the ``bench`` fixture.

Installing hilbench is all a user's test suite needs; no conftest import::

    def test_fails_safe(bench):
        bench.start(faults=["drop:TankLevel@2-"])
        bench.set_setpoint(1.0)
        bench.advance(2.0)
        bench.expect("EcuStatus", within=0.2, State="FAILSAFE")

See ``hilbench.testing.Bench`` for the API.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from .testing import Bench

__all__ = ["bench"]


@pytest.fixture
def bench(tmp_path: Path) -> Iterator[Bench]:
    """A ``hilbench.testing.Bench`` for one test, its logs under ``tmp_path / "bench"``;
    call ``bench.start(...)`` first. Everything it started (threads, buses, the log) is
    stopped at the end of the test, whether it passed or failed."""
    # Imported here: every pytest run on a machine with hilbench loads this plugin, and the
    # bench (numpy, cantools, the nodes) is only worth loading for a test that uses it.
    from .testing import Bench

    b = Bench(tmp_path / "bench")
    try:
        yield b
    finally:
        b.stop()
