"""Start-up: ``hilbench --help``, every command's ``--help`` and the node processes'
``--help`` build their parsers and print them without importing the heavy libraries (numpy,
scipy, matplotlib, cantools, python-can). A behaviour test, in a fresh interpreter, reading
``sys.modules`` after the CLI has run; no timing (the start-up figures come from
``tools/startup_benchmark.py``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from conftest import ROOT
from hilbench.commands import COMMANDS

HEAVY = ("numpy", "scipy", "matplotlib", "cantools", "can")

#: Runs ``python -m MODULE ARGS`` (``sys.argv[1]`` is MODULE), then prints (on stderr, as
#: the last line) which of the heavy top-level packages are loaded.
WRAPPER = f"""
import json, runpy, sys
module = sys.argv[1]
sys.argv = [module, *sys.argv[2:]]
try:
    runpy.run_module(module, run_name="__main__", alter_sys=True)
except SystemExit:
    pass
print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)), file=sys.stderr)
"""


def _run(*args: str, module: str = "hilbench") -> tuple[str, list[str]]:
    proc = subprocess.run(
        [sys.executable, "-c", WRAPPER, module, *args], cwd=ROOT, capture_output=True, text=True
    )
    return proc.stdout, json.loads(proc.stderr.splitlines()[-1])


@pytest.mark.slow
def test_help_lists_every_command_without_the_heavy_libraries():
    stdout, loaded = _run("--help")
    assert loaded == []
    for name in ("paper", "run", "sweep", "replay", "diff"):
        assert f"    {name} " in stdout  # its line in the commands list
    assert "reproduce the paper's Table I" in stdout  # a command's help line, not only names
    # The lazy table must not cost a named command its parser: the oracle is an option of
    # run's (from the settings model) and diff's positionals, in their --help.
    stdout, _ = _run("run", "--help")
    assert "--ecu-period" in stdout
    stdout, _ = _run("diff", "--help")
    assert "A.log" in stdout and "B.log" in stdout


@pytest.mark.slow
def test_a_command_without_scenario_options_helps_without_them_too():
    # diff's options are its own (no settings model): its --help needs no numerics either,
    # and it still lists them.
    stdout, loaded = _run("diff", "--help")
    assert loaded == []
    assert "--time-tolerance" in stdout


@pytest.mark.slow
@pytest.mark.parametrize("name", list(COMMANDS))
def test_every_commands_help_without_the_heavy_libraries(name):
    # Each command's parser is its own module's (and the settings model's, for scenario
    # options): its --help prints that parser and loads none of the numerics a run needs.
    stdout, loaded = _run(name, "--help")
    assert loaded == []
    assert stdout.startswith(f"usage: hilbench {name}")  # the command's own parser, printed
    assert "--help" in stdout


@pytest.mark.slow
@pytest.mark.parametrize(
    "module, option",
    [("firmware_sim", "--kp"), ("plant_sim", "--voltage-timeout")],
)
def test_the_node_processes_help_without_the_heavy_libraries(module, option):
    # The node processes' parsers come from the same settings sections (their options from
    # EcuConfig and the plant's); printing them needs no numpy, cantools or python-can.
    stdout, loaded = _run("--help", module=module)
    assert loaded == []
    assert f"usage: {module}" in stdout
    assert option in stdout


#: In a fresh interpreter: limit BLAS first, as a node process does before it builds its
#: node, then load numpy and scipy (as the node's build does now), and print their BLAS
#: libraries' thread counts.
LATE_BLAS = """
import json
from nodekit.blas import single_threaded_blas
single_threaded_blas()
import numpy, scipy.linalg
from threadpoolctl import threadpool_info
print(json.dumps([i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]))
"""


#: ``python -m hilbench`` as a user runs it, its command replaced by one that loads numpy
#: and scipy (as every run does) and prints their BLAS libraries' thread counts.
PROGRAM_BLAS = """
import json, runpy, sys
from hilbench import cli

def command(argv=None):
    import numpy, scipy.linalg
    from threadpoolctl import threadpool_info
    print(json.dumps([i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]))
    return 0

cli.main = command
sys.argv = ["hilbench", "run"]
runpy.run_module("hilbench", run_name="__main__")
"""


@pytest.mark.slow
@pytest.mark.parametrize(
    "program",
    [
        # A node process: its settings need no numpy, so numpy and scipy are loaded after
        # it limits BLAS; they must come up in one thread all the same (their spinning
        # threads would take the cores the real-time deadlines need).
        LATE_BLAS,
        # hilbench: a bench's numerics are 4x4 products, and OpenBLAS's idle workers spin
        # on the other core (a fifth of a second of CPU at start-up alone:
        # tools/startup_benchmark.py's cpu column).
        PROGRAM_BLAS,
    ],
    ids=["node-process", "hilbench"],
)
def test_blas_runs_in_one_thread(program):
    # The oracle is threadpoolctl's count; on this 2-core host it is 2 without the limit.
    pytest.importorskip("threadpoolctl")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    proc = subprocess.run(
        [sys.executable, "-c", program], cwd=ROOT, capture_output=True, text=True, env=env
    )
    threads = json.loads(proc.stdout.strip().splitlines()[-1])
    assert threads and set(threads) == {1}, proc.stderr
