"""Shared fixtures: one run of the paper suite for the tests that read its outputs, and a
guard that fails any test which leaves a python-can bus open (python-can's own conftest
does the same)."""

from __future__ import annotations

import json
from pathlib import Path

import can.interfaces.virtual
import pytest

import hilbench.vbus
from hilbench.cli import main

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "pump.dbc"


@pytest.fixture(autouse=True)
def no_leaked_buses():
    yield
    leaked = dict(hilbench.vbus._channels)
    leaked_virtual = {k: v for k, v in can.interfaces.virtual.channels.items() if v}
    hilbench.vbus._channels.clear()
    assert not leaked, f"test left hilbench buses open: {leaked}"
    assert not leaked_virtual, f"test left python-can virtual buses open: {leaked_virtual}"


@pytest.fixture(scope="session")
def paper_run(tmp_path_factory):
    """``hilbench paper`` at the paper preset (1 ms), run once through the CLI."""
    out = tmp_path_factory.mktemp("paper")
    status = main(["paper", "--out", str(out), "--jobs", "2"])
    assert status == 0
    data = json.loads((out / "paper.json").read_text())
    return out, data
