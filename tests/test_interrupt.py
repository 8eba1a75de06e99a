"""Nothing lost: a virtual-time run interrupted by SIGINT (Ctrl-C) or SIGTERM mid-run.

The run is a subprocess with a long ``--duration``, signalled once its log has grown. It
must exit 130 (SIGINT) or 143 (SIGTERM) with one line that says how many frames the log
holds; the log must parse to its last line with python-can's ``LogReader``, hold that
many frames, and show that nothing the nodes sent is missing. The oracle for "nothing
missing" is the frames themselves, decoded with cantools from the DBC: every periodic
message (MotorVoltage, TankLevel, PumpSpeed, EcuStatus) has its alive counter advancing by
exactly one per frame (mod 16) and its timestamps exactly one period apart from the first period on,
and
each one's last frame lies within one period of the log's end: no gap inside, none at the
end.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import can
import cantools
import pytest

from conftest import DBC

pytestmark = pytest.mark.slow  # processes, real time or whole scenarios

DB = cantools.database.load_file(str(DBC))
COUNTED = {m.frame_id: m for m in DB.messages if "Counter" in {s.name for s in m.signals}}


def _interrupt(args: list[str], log_glob: str, out: Path, signum: int) -> tuple[int, str, Path]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbench", *args, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        for _ in range(600):  # up to a minute for the log to pass 200 kB
            logs = list(out.glob(log_glob))
            if logs and logs[0].stat().st_size > 200_000:
                break
            time.sleep(0.1)
        else:
            pytest.fail("the run never wrote its log")
        proc.send_signal(signum)  # to the process, as `kill PID` does
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    return proc.returncode, err, logs[0]


def _check_complete(log: Path, summary: str) -> int:
    text = log.read_text()
    assert text.endswith("\n")  # no partial last line
    with can.LogReader(str(log)) as reader:
        frames = list(reader)
    assert len(frames) == text.count("\n") > 0  # every line parses
    said = re.search(r"holds the (\d+) frames sent before t = ([0-9.]+) s", summary)
    assert said, summary
    assert int(said[1]) == len(frames)
    times: dict[int, list[float]] = defaultdict(list)
    counters: dict[int, list[int]] = defaultdict(list)
    for msg in frames:
        if msg.arbitration_id in COUNTED:
            times[msg.arbitration_id].append(msg.timestamp)
            counters[msg.arbitration_id].append(
                int(COUNTED[msg.arbitration_id].decode(msg.data)["Counter"])
            )
    assert set(times) == set(COUNTED)
    end = max(msg.timestamp for msg in frames)
    for frame_id, ts in times.items():
        name = COUNTED[frame_id].name
        period = ts[1] - ts[0]
        assert 0 <= ts[0] < period, name  # from the first period (the ECU's phase may delay it)
        for k, t in enumerate(ts):  # then one frame per period: no gap
            assert t == pytest.approx(ts[0] + k * period, abs=1e-6), (name, k, t)
        assert all((b - a) % 16 == 1 for a, b in zip(counters[frame_id], counters[frame_id][1:])), (
            name
        )
        assert ts[-1] > end - period - 1e-9, name  # the last one is there too
    return len(frames)


@pytest.mark.parametrize(
    "signum,status,how", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")]
)
def test_an_interrupted_run_leaves_a_complete_log(signum, status, how, tmp_path):
    code, err, log = _interrupt(
        ["run", "--duration", "3600"], "virtual.log", tmp_path / "o", signum
    )
    lines = err.strip().splitlines()
    assert code == status, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"hilbench run: {how}; logs written so far are complete")
    assert _check_complete(log, lines[0]) > 1000


def test_an_interrupted_paper_run_leaves_a_complete_log(tmp_path):
    code, err, log = _interrupt(
        ["paper", "--jobs", "1", "--duration", "3600", "--no-plot"],
        "runs/*.log",
        tmp_path / "o",
        signal.SIGTERM,
    )
    lines = err.strip().splitlines()
    assert code == 143, err
    assert len(lines) == 1 and "Traceback" not in err, err
    _check_complete(log, lines[0])
    assert len(list((tmp_path / "o" / "runs").glob("*.log"))) == 1  # nothing more started


def _children(name: str) -> list[int]:
    """Pids of this process's children whose command line has ``name`` (Linux /proc)."""
    pids = []
    for task in Path(f"/proc/{os.getpid()}/task").iterdir():
        try:
            children = (task / "children").read_text().split()
        except OSError:
            continue
        for pid in children:
            try:
                cmdline = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if name.encode() in cmdline:
                pids.append(int(pid))
    return pids


@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc")
def test_a_node_process_killed_mid_run_is_reported(remote_server, tmp_path, capsys):
    """A real-time run with node processes on the remote bus; the ECU process is killed
    with SIGKILL (no summary, no message) once the run is under way: one line naming the
    ECU and how it ended, exit status 2, and the log written so far complete."""
    import threading

    from hilbench.cli import main

    killed: list[int] = []

    def kill_the_ecu() -> None:
        for _ in range(300):
            log = tmp_path / "o" / "realtime.log"
            pids = _children("firmware_sim")
            if pids and log.exists() and log.stat().st_size > 2000:
                time.sleep(0.3)
                os.kill(pids[0], signal.SIGKILL)
                killed.append(pids[0])
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_the_ecu, daemon=True)
    killer.start()
    status = main(
        [
            "run",
            "--realtime",
            "--bus",
            remote_server,
            "--duration",
            "3",
            "--ecu-period",
            "0.01",
            "--step-at",
            "0.305",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    killer.join(timeout=10)
    err = capsys.readouterr().err
    assert killed, "the ECU process was never seen"
    lines = err.strip().splitlines()
    assert status == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    assert "ecu process stopped (exit -9)" in lines[0], lines[0]
    log = tmp_path / "o" / "realtime.log"
    text = log.read_text()
    assert text.endswith("\n")
    with can.LogReader(str(log)) as reader:
        assert sum(1 for _ in reader) == text.count("\n") > 0
