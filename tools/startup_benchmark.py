"""Start-up benchmark: how long each ``--help`` takes, and how long a virtual-time ``hilbench
run`` takes to reach its first simulated step, as whole processes.

Run from the project root::

    .venv/bin/python tools/startup_benchmark.py                    # this tree, 7 runs each
    .venv/bin/python tools/startup_benchmark.py --against ../main/.venv/bin/python
    .venv/bin/python tools/startup_benchmark.py --repeat 3 --json startup.json

Rows
----
``hilbench --help``, ``hilbench CMD --help`` for every command, ``python -m firmware_sim
--help`` and ``python -m plant_sim --help``
    Wall time from before the process is started to its exit (``time.perf_counter`` around
    ``subprocess.run``), output thrown away.
``run: first step``
    ``hilbench run`` in virtual time (the default scenario, outputs to a temporary
    directory), from before the process is started to the moment the virtual-time runtime is
    asked to step (``hilbench.runtime.VirtualRuntime.run`` is entered): the imports the run
    needs, the settings, the DBC, building the nodes and opening the buses. The child runs
    the CLI in-process with that method wrapped, notes ``time.monotonic()`` there (one clock
    for both processes) and leaves at once (``os._exit``), so nothing of the run is timed.
``run: first step + its imports``
    The same, with what the first step itself imports (scipy.linalg, for the plant's first
    exact discretisation, and cryptography, for the first SecOC-signed frame: they are
    imported where they are first used, no longer when the packages are) imported before the
    time is noted: the time to a run that is ready to step, all its libraries loaded.
``run: whole``
    The same ``hilbench run`` to its end (10 s simulated after the step, the log, the JSON
    and the report): for scale.
``floor: ...``
    ``python -c "import ...; os._exit(0)"`` of the libraries a virtual-time run cannot do
    without (numpy, python-can, cantools; then also scipy.linalg for the plant's exact
    discretisation and cryptography for SecOC, which the run imports at its first step),
    leaving as the first-step child does: what no change to the bench's own code can go
    below.

Each row is timed twice: wall seconds, and CPU seconds (user + system of the child, from
``RUSAGE_CHILDREN``). On a machine shared with other work the wall figure waits for a core;
the CPU figure is about what the wall figure is on a quiet machine (start-up is one thread).

Python's cache of compiled modules is on, as in a user's install (``PYTHONDONTWRITEBYTECODE``
is dropped from the children's environment), in a temporary folder of its own
(``PYTHONPYCACHEPREFIX``), so neither tree is written to; the warm-up run fills it.

With ``--against PYTHON`` (another tree's interpreter, e.g. main's ``.venv/bin/python``) each
row is measured for both, in turn (A B A B ...; so slow drift of the machine hits both
alike), and the ratio of the medians is printed. Every figure is the MEDIAN of ``--repeat``
runs after one warm-up; the min-max spread is printed beside it. The targets (every ``--help``
under 0.3 s; the first step within 0.5 s) are printed with PASS/MISS for this tree; the exit
status is 0 whatever the verdict: it is a benchmark, not a test. On a loaded machine the
figures are pessimistic: the load average is printed first.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

Timing = tuple[float, float]  #: (wall s, CPU s) of one process

HELP_TARGET_S = 0.3
FIRST_STEP_TARGET_S = 0.5
ROOT = Path(__file__).resolve().parent.parent

#: The child of ``run: first step``: runs ``python -m hilbench ARGS`` in this process, with
#: the runtime's ``run`` wrapped (patched when ``hilbench.runtime`` is first imported, so
#: the import order is the command's own), printing ``time.monotonic()`` at its first call.
FIRST_STEP_CHILD = r"""
import importlib.abc, importlib.util, os, runpy, sys, time

STEP_IMPORTS = sys.argv.pop(1).split(",") if sys.argv[1:2] != ["run"] else []

def first_step(*args, **kwargs):
    for name in STEP_IMPORTS:
        __import__(name)
    os.write(2, f"FIRST-STEP {time.monotonic()!r}\n".encode())
    os._exit(0)

class Patch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name != "hilbench.runtime":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec(name)
        run_module = spec.loader.exec_module

        def exec_module(module):
            run_module(module)
            module.VirtualRuntime.run = first_step

        spec.loader.exec_module = exec_module
        return spec

sys.meta_path.insert(0, Patch())
sys.argv = ["hilbench", *sys.argv[1:]]
runpy.run_module("hilbench", run_name="__main__", alter_sys=True)
os.write(2, b"NO-STEP\n")
"""


def help_rows() -> list[tuple[str, list[str]]]:
    """(label, argv after the interpreter) of every ``--help`` row."""
    sys.path.insert(0, str(ROOT))
    from hilbench.commands import COMMANDS  # the standard library alone

    rows = [("hilbench --help", ["-m", "hilbench", "--help"])]
    rows += [(f"hilbench {name} --help", ["-m", "hilbench", name, "--help"]) for name in COMMANDS]
    rows += [(f"{m} --help", ["-m", m, "--help"]) for m in ("firmware_sim", "plant_sim")]
    return rows


#: The libraries a virtual-time run needs, imported and nothing else (the ``floor`` rows).
FLOORS = {
    "floor: numpy, can, cantools": "import numpy, can, cantools",
    "floor: + scipy.linalg, cryptography": "import numpy, can, cantools, scipy.linalg, "
    "cryptography.hazmat.primitives.cmac",
}
#: What the first step imports (``run: first step + its imports``).
STEP_IMPORTS = "scipy.linalg,cryptography.hazmat.primitives.cmac"


def child_env(cache: Path) -> dict[str, str]:
    """The children's environment: compiled modules cached, in ``cache``."""
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPYCACHEPREFIX"] = str(cache)
    return env


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def time_process(python: str, argv: list[str], cwd: Path, env: dict[str, str]) -> Timing:
    """(wall, CPU) seconds from before the process starts to its exit; for the first-step
    child, wall to the moment it reports."""
    cpu0 = _cpu_s()
    t0 = time.monotonic()
    proc = subprocess.run(
        [python, *argv],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        check=False,
    )
    wall = time.monotonic() - t0
    cpu = _cpu_s() - cpu0
    if proc.returncode != 0:
        raise SystemExit(f"{python} {' '.join(argv)}: exit {proc.returncode}: {proc.stderr!r}")
    if argv[:2] == ["-c", FIRST_STEP_CHILD]:
        marks = [line for line in proc.stderr.splitlines() if line.startswith("FIRST-STEP ")]
        if not marks:
            raise SystemExit(f"{python}: hilbench run never stepped: {proc.stderr!r}")
        wall = float(marks[0].split()[1]) - t0
    return wall, cpu


def measure(
    pythons: list[str], repeat: int, work: Path, rows: list[tuple[str, list[str]]], whole: bool
) -> dict[str, dict[str, list[Timing]]]:
    """``{label: {python: [(wall, cpu), ...]}}``, the pythons interleaved run by run."""
    env = child_env(work / "pycache")
    out = str(work / "out")
    jobs = [
        *rows,
        ("run: first step", ["-c", FIRST_STEP_CHILD, "run", "--out", out]),
        (
            "run: first step + its imports",
            ["-c", FIRST_STEP_CHILD, STEP_IMPORTS, "run", "--out", out],
        ),
    ]
    if whole:
        jobs.append(("run: whole", ["-m", "hilbench", "run", "--out", out]))
    # os._exit, as the first-step child leaves: no interpreter shut-down in either figure.
    jobs += [(label, ["-c", f"{code}; import os; os._exit(0)"]) for label, code in FLOORS.items()]
    results: dict[str, dict[str, list[Timing]]] = {}
    for label, argv in jobs:
        per = results.setdefault(label, {p: [] for p in pythons})
        for i in range(repeat + 1):  # the first is a warm-up (the module cache, the page cache)
            for python in pythons:
                t = time_process(python, argv, work, env)
                if i:
                    per[python].append(t)
        print(f"  measured {label}", file=sys.stderr, flush=True)
    return results


def target_of(label: str) -> float | None:
    if label.endswith("--help"):
        return HELP_TARGET_S
    return FIRST_STEP_TARGET_S if label.startswith("run: first step") else None


def medians(xs: list[Timing]) -> Timing:
    return statistics.median(t[0] for t in xs), statistics.median(t[1] for t in xs)


def report(results: dict[str, dict[str, list[Timing]]], pythons: list[str]) -> str:
    """One row per figure: wall median (min-max) and CPU median, per tree, and the ratio."""
    this = pythons[0]
    head = f"{'':36} {'this tree: wall (min-max)':>26} {'cpu':>6}"
    if len(pythons) > 1:
        head += f" {'--against: wall (min-max)':>26} {'cpu':>6} {'wall, cpu this/against':>23}"
    lines = [head]
    for label, per in results.items():
        line = f"{label:36}"
        for python in pythons:
            walls = [t[0] for t in per[python]]
            wall, cpu = medians(per[python])
            line += f" {wall:7.3f} ({min(walls):.3f}-{max(walls):.3f}) {cpu:6.3f}"
        if len(pythons) > 1:
            (wa, ca), (wb, cb) = medians(per[this]), medians(per[pythons[1]])
            line += f" {wa / wb:11.2f} {ca / cb:11.2f}"
        target = target_of(label)
        if target is not None:
            wall, cpu = medians(per[this])
            verdict = "PASS" if wall < target else "MISS"
            line += f"   < {target:g} s: wall {verdict}, cpu {'PASS' if cpu < target else 'MISS'}"
        lines.append(line)
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeat", type=int, default=7, help="counted runs per row (default 7)")
    p.add_argument(
        "--python", default=sys.executable, help="this tree's interpreter (default: this one)"
    )
    p.add_argument("--against", metavar="PYTHON", help="another tree's interpreter, in turn")
    p.add_argument("--no-whole", action="store_true", help="skip the whole run's row")
    p.add_argument("--json", type=Path, metavar="FILE", help="also write the figures here")
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error("--repeat: at least 1")
    pythons = [args.python] + ([args.against] if args.against else [])
    load = os.getloadavg()
    print(
        f"start-up benchmark: {os.cpu_count()} cores, load average "
        f"{load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1, 5, 15 min); median of {args.repeat} "
        "runs after one warm-up, wall seconds from before the process starts"
    )
    for name, python in zip(("this tree", "--against"), pythons):
        print(f"  {name}: {python}")
    with tempfile.TemporaryDirectory(prefix="hilbench-startup-") as tmp:
        results = measure(pythons, args.repeat, Path(tmp), help_rows(), not args.no_whole)
    end = os.getloadavg()
    print(report(results, pythons))
    print(f"load average at the end: {end[0]:.2f} {end[1]:.2f} {end[2]:.2f}")
    if args.json is not None:
        args.json.write_text(
            json.dumps(
                {
                    "load_average": [load, end],
                    "pythons": pythons,
                    "seconds": results,
                    "median_wall_cpu_s": {
                        label: {p: medians(xs) for p, xs in per.items()}
                        for label, per in results.items()
                    },
                },
                indent=2,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
