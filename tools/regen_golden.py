"""Regenerate the golden logs of ``tests/test_golden.py``, on purpose.

    .venv/bin/python tools/regen_golden.py

Each golden log is what one ``hilbench run`` command line writes (virtual time, so the
same bytes every time): the command lines are ``GOLDEN`` below, and ``tests/golden/
manifest.json`` records, for each file, the arguments that made it. The test reruns each
command line and fails with the ``hilbench diff`` report when the ECU's output (or
anything else on the bus) changed. When a change is intended, run this, look at
``git diff --stat tests/golden``, and commit the new files with the reason in the commit
message. Any one file can be checked by hand:

    hilbench run ARGS... --out /tmp/x && hilbench diff tests/golden/FILE /tmp/x/virtual.log
"""

from __future__ import annotations

import json
from pathlib import Path

from hilbench.cli import build_parser
from hilbench.commands.options import scenario_from_args
from hilbench.scenario import Scenario, run_scenario

ROOT = Path(__file__).resolve().parents[1]
GOLDEN_DIR = ROOT / "tests" / "golden"
MANIFEST = GOLDEN_DIR / "manifest.json"

#: (file, what it covers, ``hilbench run`` arguments): a 10 ms ECU (the run's default, its
#: task 1 ms after the sensors), the step at 0.5 s, 1 s after it; small text files.
GOLDEN: list[tuple[str, str, list[str]]] = [
    ("pid-12-15-3.log", "the paper's PID 12/15/3, the step response", ["--duration", "1"]),
    (
        "p-10.log",
        "the paper's P 10: proportional only",
        ["--kp", "10", "--ki", "0", "--kd", "0", "--duration", "1"],
    ),
    (
        "pid-drop-level.log",
        (
            "PID 12/15/3 with the level frames dropped in [1, 1.2) s: "
            "the ECU fails safe at 1.051 s and runs again at 1.241 s"
        ),
        ["--duration", "1", "--fault", "drop:TankLevel@1-1.2"],
    ),
    (
        "pid-latency.log",
        "PID 12/15/3 behind a wire with 20 ms latency",
        ["--duration", "1", "--latency", "0.02"],
    ),
]


def golden_scenario(args: list[str]) -> Scenario:
    """The scenario ``hilbench run ARGS`` runs (the CLI's own parser, no copy of it)."""
    return scenario_from_args(build_parser().parse_args(["run", *args]))


def main() -> None:
    GOLDEN_DIR.mkdir(parents=True, exist_ok=True)
    entries = []
    for file, what, args in GOLDEN:
        result = run_scenario(golden_scenario(args), GOLDEN_DIR / file)
        entries.append(
            {
                "file": file,
                "what": what,
                "hilbench_run": args,
                "frames": sum(result.frames.values()),
            }
        )
        print(
            f"{file}: {sum(result.frames.values())} frames, "
            f"{(GOLDEN_DIR / file).stat().st_size} bytes ({what})"
        )
    manifest = {
        "regenerate": "python tools/regen_golden.py",
        "made_by": "hilbench run ARGS (virtual time): each file is the log it writes",
        "logs": entries,
    }
    MANIFEST.write_text(json.dumps(manifest, indent=2) + "\n")


if __name__ == "__main__":
    main()
