"""Shared fixtures: one run of the paper suite for the tests that read its outputs, and a
guard that fails any test which leaves a python-can bus open (python-can's own conftest
does the same)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import can.interfaces.virtual
import pytest

import hilbench.vbus
from hilbench.cli import main

ROOT = Path(__file__).resolve().parents[1]
DBC = ROOT / "dbc" / "pump.dbc"

#: Inside tools/vm-run: an emulated CPU, so real-time bounds are loose there (see test_back2back).
IN_VM = os.environ.get("HILBENCH_IN_VM") == "1"


def run_json(path):
    return json.loads(path.read_text())["runs"][0]


#: A comparison with virtual time assumes every control cycle used the sample of its own
#: cycle, as in virtual time. When the host wakes the plant late, the ECU acts on the
#: previous sample (a stale command, counted from the traffic). Measured here (PID
#: 12/15/3, 10 ms, about 220 commands): with up to 2 stale commands the overshoot stayed
#: within 1 point of virtual time; with 70 or more (a loaded host) it was off by 1 to 26
#: points. On a shared 2-core machine the host sometimes falls behind, and the run is
#: tried again.
MAX_STALE = 0.01


def realtime_run(args, out, tries=4):
    """Run the real-time leg until at most 1 % of the commands were stale (up to ``tries``
    times); skip, saying why, if the host never kept up. The bounds are then checked."""
    fewest = None
    for i in range(tries):
        assert main([*args, "--realtime", "--out", str(out / f"try{i}")]) == 0
        row = run_json(out / f"try{i}" / "run.json")
        t = row["timing"]
        stale = t["stale_commands"] / max(t["sensor_to_actuator_latency_us"]["n"], 1)
        if stale <= MAX_STALE:
            row["_dir"] = str(out / f"try{i}")
            return row
        fewest = stale if fewest is None else min(fewest, stale)
    pytest.skip(f"host too busy for a real-time comparison: {100 * fewest:.1f} % of the ECU's "
                f"commands came from a stale sample in the best of {tries} tries")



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


def start_remote_server(channel: str) -> tuple[subprocess.Popen[bytes], str]:
    """python-can-remote's server on a free loopback port (nothing listens beyond
    127.0.0.1: its default is 0.0.0.0); returns the process and the ``remote:`` bus spec."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen([sys.executable, "-m", "can_remote", "-i", "virtual", "-c", channel,
                             "-H", "127.0.0.1", "-p", str(port)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            break
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                proc.kill()
                raise RuntimeError("python-can-remote's server did not come up") from None
            time.sleep(0.1)
    return proc, f"remote:ws://127.0.0.1:{port}/"


@pytest.fixture
def remote_server():
    proc, spec = start_remote_server("remote-test")
    try:
        yield spec
    finally:
        proc.terminate()
        proc.wait(timeout=10)
