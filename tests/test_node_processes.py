"""``python -m firmware_sim`` and ``python -m plant_sim`` as a user runs them.

Here on python-can's virtual bus, alone (the bus is per process: they cannot see each
other); the loop across processes on vcan runs inside tools/vm-run (next issue). What is
checked here: a signal is a clean stop with a summary, and bad input is one line.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import readline_within

pytestmark = pytest.mark.slow  # processes, real time or whole scenarios


def _start(module, *args):
    return subprocess.Popen(
        [sys.executable, "-m", module, "--bus", "virtual:proc", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, HILBENCH_SECOC_KEY="5e" * 16),  # the ECU's command key
    )


@pytest.mark.parametrize(
    "module,args,sig",
    [
        ("plant_sim", ["--level-period", "0.01"], signal.SIGTERM),
        ("firmware_sim", ["--period", "0.01", "--kp", "12"], signal.SIGINT),
    ],
)
def test_a_signal_stops_the_node_cleanly_with_a_summary(module, args, sig):
    proc = _start(module, *args)
    try:
        # Wait for the event, not for a guess at start-up time: the line the node prints
        # after its first step (a generous deadline, for a loaded host).
        first = readline_within(proc, 60.0)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert err == ""
    node = {"plant_sim": "plant", "firmware_sim": "ecu"}[module]
    started = json.loads(first)
    assert started["node"] == node and started["bus"] == "virtual:proc"
    assert abs(started["started_wall_s"] - time.time()) < 120
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["node"] == node
    assert summary["timing"]["steps"] > 0 and summary["timing"]["send_errors"] == 0
    assert summary["timing"]["frames_out"] >= summary["timing"]["steps"]
    assert summary["counters"] is not None


BAD = [
    ("firmware_sim", ["--period", "-1"], "--period"),
    ("firmware_sim", ["--phase", "0.5", "--period", "0.01"], "phase"),
    ("firmware_sim", ["--kp", "fast"], "--kp"),
    ("plant_sim", ["--bus", "kvasr:0"], "unknown interface 'kvasr'"),
    (
        "plant_sim",
        ["--bus", "socketcan:hb-nonexistent"],
        "cannot open bus socketcan:hb-nonexistent",
    ),
    ("plant_sim", ["--dbc", "/nonexistent/pump.dbc"], "/nonexistent/pump.dbc"),
    ("plant_sim", ["--frobnicate"], "--frobnicate"),
]


@pytest.mark.parametrize("module,args,says", BAD, ids=[f"{m} {' '.join(a)}" for m, a, _ in BAD])
def test_bad_input_is_one_line_and_status_2(module, args, says):
    cmd = [sys.executable, "-m", module, *args]
    if "--bus" not in args:
        cmd += ["--bus", "virtual:bad"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=30, check=False)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert says in lines[0] and lines[0].startswith(f"{module}: error: ")


def test_a_dbc_without_a_needed_signal_is_refused_as_the_harness_does(tmp_path):
    """The contract check lives with the contract (pump_dbc): same words in a node process."""
    from conftest import DBC

    broken = tmp_path / "no_level.dbc"
    broken.write_text(
        "".join(line for line in DBC.read_text().splitlines(keepends=True) if " Level " not in line)
    )
    proc = subprocess.run(
        [sys.executable, "-m", "firmware_sim", "--dbc", str(broken), "--bus", "virtual:bad"],
        capture_output=True,
        text=True,
        timeout=30,
        check=False,
    )
    assert proc.returncode == 2
    assert (
        proc.stderr.strip() == f"firmware_sim: error: {broken}: signal TankLevel.Level is missing"
    )


# -- the harness waits for its own node processes' cold start ------------------------------


def _with_plant(monkeypatch, wrap):
    """``hilbench run --realtime``'s node commands with the plant's wrapped by ``wrap``."""
    import hilbench.realtime as realtime

    real = realtime._process_commands

    def commands(*args, **kwargs):
        cmds = real(*args, **kwargs)
        cmds["plant"] = wrap(cmds["plant"])
        return cmds

    monkeypatch.setattr(realtime, "_process_commands", commands)
    return realtime


def test_a_node_process_that_sends_nothing_is_named_in_one_line(
    tmp_path, remote_server, monkeypatch, capsys
):
    """A plant process that runs but never sends (a stand-in: a Python that only waits for
    its stdin's EOF, as ``--supervised`` does; the test is about the harness's wait, not the
    plant): after ``NODE_START_S`` the run says which process sent nothing, on which bus,
    exit 2; the real ECU beside it is stopped cleanly."""
    from hilbench.cli import main

    realtime = _with_plant(monkeypatch, lambda cmd: [sys.executable, "-c", "input()"])
    monkeypatch.setattr(realtime, "NODE_START_S", 2.0)
    args = ["run", "--realtime", "--bus", remote_server, "--out", str(tmp_path)]
    assert main(args) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines == [
        f"hilbench run: error: the plant process sent no frame on {remote_server} in 2 s of "
        "starting: it is running, but not on that bus, or not stepping"
    ]


def test_the_wait_for_run_counts_from_the_node_processes_first_frames(
    tmp_path, remote_server, monkeypatch
):
    """A plant that takes 6 s to start (a slow machine's cold start: the real plant behind a
    6 s sleep) while the run allows the ECU 3 s to reach RUN (``RUN_WAIT_STEPS``, 30 of the
    tester's 100 ms steps): the 3 s count from the plant's first frame, so the run steps
    and the step is applied. Counted from the run's start, as before, it gave up at 3 s."""
    from hilbench.cli import main

    delay = "import os, sys, time; time.sleep(6); os.execv(sys.argv[1], sys.argv[1:])"
    realtime = _with_plant(monkeypatch, lambda cmd: [sys.executable, "-c", delay, *cmd])
    monkeypatch.setattr(realtime, "RUN_WAIT_STEPS", 30)
    out = tmp_path / "out"
    args = ["run", "--realtime", "--bus", remote_server, "--duration", "1", "--out", str(out)]
    assert main(args) == 0
    row = json.loads((out / "run.json").read_text())["runs"][0]
    assert row["frames"]["TankLevel"] > 0  # exit 0: the ECU reached RUN, the step was applied
