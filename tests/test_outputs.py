"""Nothing clobbered: what the commands write, and what they never write over.

- one writer per output folder: a second ``hilbench`` on the same ``--out`` is refused in
  one line naming the first one's pid (the lock is held here by a helper process, so no
  test waits for a run to get going);
- no command writes over its inputs (logs, DBCs, scenario and key files), nor one output
  over another, nor through a symbolic link inside ``--out``: one line, exit 2, the input
  byte for byte as it was;
- a full disk (a 200 kB tmpfs mounted for the test; skipped where mounting is not
  allowed): one line naming the file, exit 2, no temporary or half-written files left,
  logs and sweep rows whole up to their last line;
- a sweep signalled in its parent only (SIGINT, SIGTERM) keeps the row of every run that
  finished, and its worker processes stop with it (SIGTERM or SIGKILL of the parent).

The oracles are the files themselves: bytes before and after, every line of a log parsed
by python-can's ``LogReader``, CSV rows against the logs of the runs that finished.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import can
import pytest

from conftest import DBC
from hilbench.cli import main

#: The lock file's name (``hilbench.outputs.LOCK_NAME``, spelled out so that every test
#: but the helpers' own runs, and fails, on code without that module).
LOCK_NAME = ".hilbench.lock"

GOOD_KEY = "00112233445566778899aabbccddeeff\n"


def _one_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


# -- one writer per folder -------------------------------------------------------------------

#: A process that holds ``OUT``'s lock as hilbench does (flock, its pid in the file),
#: says so on stdout, and holds it until its stdin closes.
HOLDER = textwrap.dedent(
    """
    import fcntl, os, sys
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    os.write(fd, f"{os.getpid()}\\n".encode())
    print("locked", flush=True)
    sys.stdin.read()
    """
)


@pytest.fixture
def held_out(tmp_path: Path) -> Iterator[tuple[Path, int, subprocess.Popen[str]]]:
    out = tmp_path / "same"
    out.mkdir()
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(out / LOCK_NAME)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None and proc.stdout.readline() == "locked\n"
        yield out, proc.pid, proc
    finally:
        proc.communicate("")  # EOF: the holder ends, its lock goes with it


@pytest.mark.slow
@pytest.mark.parametrize(
    "args",
    [
        ["run", "--duration", "0.2"],
        ["replay", "LOG"],
        ["sweep", "SWEEP", "--jobs", "1", "--no-plot"],
    ],
    ids=["run", "replay", "sweep"],
)
def test_a_second_writer_on_one_out_is_refused_naming_the_first(args, held_out, tmp_path, capsys):
    out, pid, holder = held_out
    main(["run", "--duration", "0.5", "--out", str(tmp_path / "src")])
    sweep = tmp_path / "s.toml"
    sweep.write_text('[base]\nrun.duration_s = 0.2\n[grid]\n"ecu.period_s" = [0.01]\n')
    args = [
        {"LOG": str(tmp_path / "src" / "virtual.log"), "SWEEP": str(sweep)}.get(a, a) for a in args
    ]
    capsys.readouterr()
    assert main([*args, "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert f"--out {out}" in line and f"pid {pid}" in line, line
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing written
    holder.communicate("")  # the first writer ends: the folder is free again
    assert main([*args, "--out", str(out)]) in (0, 1)  # (replay: 1, the ECU's frames differ)
    assert len(list(out.iterdir())) > 1


# -- never over an input ---------------------------------------------------------------------


def _inputs(tmp: Path) -> None:
    (tmp / "o").mkdir()
    (tmp / "my.dbc").write_bytes(DBC.read_bytes())
    (tmp / "s.toml").write_text("[run]\nduration_s = 0.2\n")
    (tmp / "k.key").write_text(GOOD_KEY)
    (tmp / "sweep.toml").write_text(
        '[base]\nrun.duration_s = 0.2\n[grid]\n"ecu.period_s" = [0.01]\n'
    )
    (tmp / "o" / "replay.log").write_text("(0.000000) vcan0 110#A000000000000000 R\n")
    (tmp / "o" / "variant.dbc").write_bytes(DBC.read_bytes())


#: (arguments, the input the one line must name); ``{t}`` is the test's folder. Every
#: command's outputs against its inputs: logs, DBCs, scenario and key files.
OVER_INPUTS = [
    (["replay", "{t}/o/replay.log", "--out", "{t}/o"], "{t}/o/replay.log"),
    (["run", "--out", "{t}/o", "--json", "{t}/o/virtual.log"], "{t}/o/virtual.log"),
    (["run", "--dbc", "{t}/my.dbc", "--json", "{t}/my.dbc", "--out", "{t}/o"], "{t}/my.dbc"),
    (
        ["run", "--resolution", "Level=0.001", "--out", "{t}/o", "--json", "{t}/o/variant.dbc"],
        "{t}/o/variant.dbc",
    ),
    (["run", "{t}/s.toml", "--json", "{t}/s.toml", "--out", "{t}/o"], "{t}/s.toml"),
    (["run", "--key-file", "{t}/k.key", "--json", "{t}/k.key", "--out", "{t}/o"], "{t}/k.key"),
    (["paper", "--dbc", "{t}/my.dbc", "--json", "{t}/my.dbc", "--out", "{t}/o"], "{t}/my.dbc"),
    (["margin", "--scenario", "{t}/s.toml", "--json", "{t}/s.toml"], "{t}/s.toml"),
    (["tune", "--scenario", "{t}/s.toml", "--json", "{t}/s.toml"], "{t}/s.toml"),
    (
        ["dbc", "--dbc", "{t}/my.dbc", "--resolution", "Level=0.001", "--out", "{t}/my.dbc"],
        "{t}/my.dbc",
    ),
    (["sweep", "{t}/o/sweep.csv", "--out", "{t}/o"], "{t}/o/sweep.csv"),
    (
        ["sweep", "{t}/o/runs/000000-p-10.log", "--out", "{t}/o", "--logs"],
        "{t}/o/runs/000000-p-10.log",
    ),
    (
        [
            "gateway",
            "--from",
            "remote:ws://127.0.0.1:1/",
            "--to",
            "remote:ws://127.0.0.1:2/",
            "--scenario",
            "{t}/s.toml",
            "--json",
            "{t}/s.toml",
        ],
        "{t}/s.toml",
    ),
]


@pytest.mark.parametrize(
    "args,named", OVER_INPUTS, ids=[" ".join(a[:1] + a[-2:]) for a, _ in OVER_INPUTS]
)
def test_no_command_writes_over_its_inputs(args, named, tmp_path, capsys):
    _inputs(tmp_path)
    if args[0] == "sweep":  # the sweep file where the sweep's rows (or logs) would go
        (tmp_path / "o" / "sweep.csv").write_text((tmp_path / "sweep.toml").read_text())
        (tmp_path / "o" / "runs").mkdir()
        (tmp_path / "o" / "runs" / "000000-p-10.log").write_text(
            (tmp_path / "sweep.toml").read_text()
        )
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    argv = [a.replace("{t}", str(tmp_path)) for a in args]
    assert main(argv) == 2
    line = _one_line(capsys)
    said = any(w in line for w in ("is the input", "is also", "which this command fills"))
    assert named.replace("{t}", str(tmp_path)) in line and said, line
    after = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file() and p.name != LOCK_NAME}
    assert after == before


@pytest.mark.parametrize("link", ["virtual.log", "run.json"])
def test_a_symbolic_link_inside_out_is_not_written_through(link, tmp_path, capsys):
    out, outside = tmp_path / "o", tmp_path / "elsewhere.txt"
    out.mkdir()
    outside.write_text("keep me\n")
    (out / link).symlink_to(outside)
    assert main(["run", "--duration", "0.2", "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert str(out / link) in line and "symbolic link" in line, line
    assert outside.read_text() == "keep me\n"
    assert (out / link).is_symlink()


def test_a_linked_folder_inside_out_is_not_written_through(tmp_path, capsys):
    out, outside = tmp_path / "o", tmp_path / "elsewhere"
    out.mkdir()
    outside.mkdir()
    (out / "runs").symlink_to(outside, target_is_directory=True)
    sweep = tmp_path / "s.toml"
    sweep.write_text('[base]\nrun.duration_s = 0.2\n[grid]\n"ecu.period_s" = [0.01]\n')
    assert main(["sweep", str(sweep), "--out", str(out), "--jobs", "1", "--logs"]) == 2
    line = _one_line(capsys)
    assert str(out / "runs") in line and "symbolic link" in line, line
    assert list(outside.iterdir()) == []


# -- whole files -----------------------------------------------------------------------------


def test_an_atomic_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    """A write that fails half way (ENOSPC raised by the writing function itself, a mock of
    the disk) leaves the old contents and nothing beside them."""
    from hilbench.errors import OutputError
    from hilbench.outputs import LOCK_NAME as NAME
    from hilbench.outputs import write_atomic

    assert NAME == LOCK_NAME
    path = tmp_path / "r.json"
    path.write_text("old\n")

    def half(f):
        f.write(b'{"half": ')
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OutputError, match=rf"^{path}: cannot write: the disk is full$"):
        write_atomic(path, half)
    assert path.read_text() == "old\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json"]
    write_atomic(path, "new\n")
    assert path.read_text() == "new\n" and oct(path.stat().st_mode & 0o777) != "0o600"


def test_cut_to_last_line(tmp_path):
    from hilbench.outputs import cut_to_last_line

    path = tmp_path / "x.log"
    path.write_bytes(b"a\nbb\nccc")
    cut_to_last_line(path)
    assert path.read_bytes() == b"a\nbb\n"
    path.write_bytes(b"no newline at all")
    cut_to_last_line(path)
    assert path.read_bytes() == b""


# -- a full disk -----------------------------------------------------------------------------


@contextlib.contextmanager
def _tmpfs(folder: Path, options: str) -> Iterator[Path]:
    """A tmpfs mounted on ``folder`` with ``options`` for the block; the test is skipped
    where this process may not mount one."""
    folder.mkdir()
    got = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
        capture_output=True,
        text=True,
    )
    if got.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {got.stderr.strip()}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", "-l", str(folder)], check=False)


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A 200 kB tmpfs: a real full disk (ENOSPC from the kernel)."""
    with _tmpfs(tmp_path / "disk", "size=200k") as disk:
        yield disk


@pytest.fixture
def read_only_disk(tmp_path: Path) -> Iterator[Path]:
    """A read-only tmpfs (EROFS from the kernel)."""
    with _tmpfs(tmp_path / "ro", "ro,size=64k") as disk:
        yield disk


@pytest.mark.slow
def test_a_read_only_folder_is_one_line(read_only_disk, capsys):
    path = read_only_disk / "level.dbc"
    assert main(["dbc", "--resolution", "Level=0.001", "--out", str(path)]) == 2
    assert _one_line(capsys) == (
        f"hilbench dbc: error: {path}: cannot write the DBC: the file system is read-only "
        "(nothing written)"
    )
    out = read_only_disk / "o"
    assert main(["run", "--duration", "0.2", "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"hilbench run: error: --out {out}: cannot create"), line


def _fill(disk: Path, leave: int = 0) -> None:
    """Fill ``disk`` up to ``leave`` bytes (tmpfs counts in pages)."""
    with open(disk / "filler", "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
                f.flush()
        except OSError:
            pass
    if leave:
        os.truncate(disk / "filler", max(0, (disk / "filler").stat().st_size - leave))


def _no_temporaries(folder: Path) -> None:
    assert [p.name for p in folder.rglob(".*.tmp")] == []


def _whole_log(path: Path) -> int:
    text = path.read_text()
    assert text == "" or text.endswith("\n")
    with can.LogReader(str(path)) as reader:
        frames = list(reader)
    assert len(frames) == text.count("\n")
    return len(frames)


@pytest.mark.slow
def test_a_full_disk_mid_run_leaves_a_whole_log_and_one_line(small_disk, capsys):
    out = small_disk / "o"
    assert main(["run", "--duration", "30", "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"hilbench run: error: {out / 'virtual.log'}: cannot write"), line
    assert "the disk is full" in line
    assert _whole_log(out / "virtual.log") > 1000
    assert not (out / "run.json").exists()
    _no_temporaries(out)


@pytest.mark.slow
def test_a_full_disk_in_paper_is_one_line_naming_the_log(small_disk, capsys):
    """The paper's runs (in worker processes) fill the disk: one line naming the log that
    could not be written, exit 2 (before: a traceback of 61 lines)."""
    out = small_disk / "o"
    assert main(["paper", "--out", str(out), "--no-plot"]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"hilbench paper: error: {out / 'runs'}/"), line
    assert "the disk is full" in line
    for log in (out / "runs").glob("*.log"):
        _whole_log(log)  # every log that was started ends at a whole line
    _no_temporaries(out)


@pytest.mark.slow
def test_a_full_disk_at_the_json_names_it_and_lists_the_log(small_disk, tmp_path, capsys):
    out, json_path = tmp_path / "o", small_disk / "run.json"  # the log fits, the JSON not
    _fill(small_disk)
    assert main(["run", "--duration", "0.5", "--out", str(out), "--json", str(json_path)]) == 2
    line = _one_line(capsys)
    assert line == (
        f"hilbench run: error: {json_path}: cannot write: the disk is full "
        f"(written: {out / 'virtual.log'})"
    )
    assert _whole_log(out / "virtual.log") > 100
    assert not json_path.exists()
    _no_temporaries(small_disk)


@pytest.mark.slow
def test_a_full_disk_leaves_no_empty_dbc(small_disk, capsys):
    _fill(small_disk)
    path = small_disk / "level.dbc"
    assert main(["dbc", "--resolution", "Level=0.001", "--out", str(path)]) == 2
    line = _one_line(capsys)
    assert line == (
        f"hilbench dbc: error: {path}: cannot write the DBC: the disk is full (nothing written)"
    )
    assert not path.exists()
    _no_temporaries(small_disk)


@pytest.mark.slow
def test_a_full_disk_mid_sweep_leaves_whole_rows(small_disk, tmp_path, capsys):
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        '[base]\nrun.duration_s = 0.2\n[[controller]]\nname = "P"\necu.kp = 10\n'
        f'[grid]\n"ecu.period_s" = {[0.01 + k / 1000 for k in range(12)]}\n'
    )
    out = small_disk / "o"
    out.mkdir()
    # Three pages left: the lock's, then one each for the CSV and the JSONL (whose rows,
    # some 600 bytes, fill it in a few runs).
    _fill(small_disk, leave=3 * 4096)
    assert main(["sweep", str(sweep), "--out", str(out), "--jobs", "1", "--no-plot"]) == 2
    line = _one_line(capsys)
    assert "cannot write" in line and "the disk is full" in line, line
    csv_text = (out / "sweep.csv").read_text()
    jsonl = (out / "sweep.jsonl").read_text().splitlines()
    rows = csv_text.splitlines()[1:]
    assert csv_text.endswith("\n") and 1 <= len(rows) == len(jsonl) < 12
    assert [r.split(",")[0] for r in rows] == [str(json.loads(j)["run"]) for j in jsonl]
    _no_temporaries(out)


@pytest.mark.slow
def test_a_full_disk_in_replay_is_one_line(small_disk, tmp_path, capsys):
    src = tmp_path / "src"
    assert main(["run", "--duration", "5", "--out", str(src)]) == 0
    capsys.readouterr()
    _fill(small_disk, leave=20_000)
    out = small_disk / "o"
    assert main(["replay", str(src / "virtual.log"), "--out", str(out)]) == 2
    line = _one_line(capsys)
    assert line.startswith(f"hilbench replay: error: {out / 'replay.log'}: cannot write"), line
    _whole_log(out / "replay.log")


# -- sweeps signalled in the parent ----------------------------------------------------------

LONG_SWEEP = """
[base]
run.duration_s = {duration}

[[controller]]
name = "P"
ecu.kp = 10

[grid]
"ecu.period_s" = [0.01, 0.011, 0.012, 0.013, 0.014, 0.015, 0.016, 0.017, 0.018, 0.019]
"""


def _start_sweep(tmp_path: Path, duration: float) -> tuple[subprocess.Popen[str], Path]:
    sweep = tmp_path / "s.toml"
    sweep.write_text(LONG_SWEEP.format(duration=duration))
    out = tmp_path / "o"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hilbench", "sweep", str(sweep), "--out", str(out)]
        + ["--jobs", "2", "--logs", "--no-plot", "--quiet"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # signals go to the parent only, never to a group
    )
    return proc, out


def _children(pid: int) -> list[int]:
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _wait_for(what: str, done, limit_s: float = 120.0) -> None:
    """Wait (polling, 0.05 s) for an event; ``limit_s`` only bounds a test that would hang."""
    deadline = time.monotonic() + limit_s
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f"never: {what}")
        time.sleep(0.05)


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def _kill_all(pids: list[int]) -> None:
    for pid in pids:
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)


def _last_time(log: Path) -> float:
    last = ""
    with open(log, encoding="utf-8") as f:
        for line in f:
            last = line
    return float(last.split(")")[0].lstrip("(")) if last else -1.0


@pytest.mark.slow
@pytest.mark.parametrize("signum,status", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_sweep_signalled_in_its_parent_keeps_every_finished_runs_row(signum, status, tmp_path):
    proc, out = _start_sweep(tmp_path, duration=20)
    workers: list[int] = []
    try:
        csv_path = out / "sweep.csv"
        _wait_for(
            "a first row",
            lambda: csv_path.exists() and len(csv_path.read_text().splitlines()) >= 2,
        )
        workers = _children(proc.pid)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_all(workers)
    assert proc.returncode == status, err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    rows = {int(line.split(",")[0]) for line in csv_path.read_text().splitlines()[1:]}
    logs = {int(p.name[:6]): _last_time(p) for p in (out / "runs").glob("*.log")}
    end = max(logs.values())
    finished = {run for run, last in logs.items() if last == end}
    assert rows == finished and len(rows) >= 1, (rows, logs)
    said = f"{len(rows)} row{'' if len(rows) == 1 else 's'}, one per run that finished"
    assert said in err, err
    for log in (out / "runs").glob("*.log"):
        _whole_log(log)
    _wait_for("the workers to end", lambda: not any(_alive(w) for w in workers), 30)


@pytest.mark.slow
def test_a_sweeps_workers_stop_when_its_parent_is_killed(tmp_path):
    proc, out = _start_sweep(tmp_path, duration=600)  # runs of minutes each
    workers: list[int] = []
    try:
        _wait_for("the runs' logs", lambda: len(list((out / "runs").glob("*.log"))) >= 2)
        workers = _children(proc.pid)
        assert len(workers) == 2
        proc.kill()
        proc.wait(timeout=30)
        _wait_for("the workers to end", lambda: not any(_alive(w) for w in workers), 30)
    finally:
        if proc.poll() is None:
            proc.kill()
        _kill_all(workers)
    for log in (out / "runs").glob("*.log"):  # each stopped at a clean point
        _whole_log(log)


# -- buses that listen beyond this machine ---------------------------------------------------


def test_a_bus_that_listens_beyond_loopback_is_said():
    from nodekit.busspec import listener_note

    note = listener_note("udp_multicast:239.74.163.2,port=43114")
    assert note is not None and "every network interface" in note and "43114" in note
    for spec in ("virtual", "socketcan:vcan0", "remote:ws://127.0.0.1:5000"):
        assert listener_note(spec) is None, spec


@pytest.mark.slow
def test_a_node_process_on_udp_multicast_says_so_in_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "plant_sim", "--bus", "udp_multicast:239.74.163.2,port=43119"]
        + ["--duration", "0.05"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    notes = [line for line in proc.stderr.splitlines() if "every network interface" in line]
    assert len(notes) == 1 and notes[0].startswith("plant_sim: note: bus udp_multicast"), (
        proc.stderr
    )


# -- what an interruption says ---------------------------------------------------------------


def _interrupt_at_instant(monkeypatch: pytest.MonkeyPatch, n: int) -> None:
    """Ctrl-C as the runtime sees it, at its ``n``-th instant: ``checkpoint`` raises there
    (a stand-in for the signal's delivery only; the run, its log and the CLI are real)."""
    import hilbench.runtime

    calls = iter(range(n))

    def checkpoint() -> None:
        if next(calls, None) is None:
            raise KeyboardInterrupt

    monkeypatch.setattr(hilbench.runtime, "checkpoint", checkpoint)


@pytest.mark.slow
def test_an_interrupted_margin_names_no_temporary_log(monkeypatch, tmp_path, capsys):
    _interrupt_at_instant(monkeypatch, 200)
    out = tmp_path / "o"
    code = main(
        ["margin", "--controller", "P 10", "--parameters", "period", "--jobs", "1"]
        + ["--out", str(out)]
    )
    assert code == 130
    line = _one_line(capsys)
    assert line == "hilbench margin: interrupted; nothing written", line


@pytest.mark.slow
def test_an_interrupted_sweep_names_its_rows_not_dev_null(monkeypatch, tmp_path, capsys):
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        '[base]\nrun.duration_s = 0.5\n[[controller]]\nname = "P"\necu.kp = 10\n'
        '[grid]\n"ecu.period_s" = [0.01, 0.02]\n'
    )
    _interrupt_at_instant(monkeypatch, 250)  # in the second run (the first has 201 instants)
    out = tmp_path / "o"
    assert main(["sweep", str(sweep), "--out", str(out), "--jobs", "1", "--no-plot"]) == 130
    line = _one_line(capsys)
    assert os.devnull not in line, line
    assert line == (
        f"hilbench sweep: interrupted; logs written so far are complete; written: "
        f"{out / 'sweep.csv'}, {out / 'sweep.jsonl'} "
        f"({out / 'sweep.csv'} holds 1 row, one per run that finished)"
    )
    assert len((out / "sweep.csv").read_text().splitlines()) == 2  # the header and run 0


def test_an_interrupted_dbc_says_nothing_of_logs(monkeypatch, tmp_path, capsys):
    import hilbench.commands.dbc

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(hilbench.commands.dbc, "derive_dbc", interrupted)
    path = tmp_path / "level.dbc"
    assert main(["dbc", "--resolution", "Level=0.001", "--out", str(path)]) == 130
    assert _one_line(capsys) == "hilbench dbc: interrupted; nothing written"
    assert not path.exists()
