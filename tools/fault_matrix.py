"""The README's fault matrix: the paper's five controllers under every fault, as Markdown.

    .venv/bin/python tools/fault_matrix.py [--json FILE]

The matrix is ``hilbench.fault_matrix`` (the test ``tests/test_fault_matrix.py`` asserts the
same cells; ``hilbench fault-matrix`` is the same run as a command). Prints the table, then
one line per cell that missed its deadline or overflowed; ``--json FILE``: also every cell,
as ``hilbench fault-matrix --json`` writes it (``hilbench report --fault-matrix FILE``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hilbench.fault_matrix import markdown_table, run_matrix, write_matrix_json


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", type=Path, default=None, metavar="FILE")
    json_path = parser.parse_args(argv).json
    cells = run_matrix()
    if json_path is not None:
        write_matrix_json(cells, json_path)
    print(markdown_table(cells))
    print()
    for c in cells:
        if not c.ok or c.overflow:
            print(
                f"- {c.case.key} / {c.controller}: reaction {c.reaction_s} "
                f"(deadline {c.deadline_s}), recovery {c.recovery_s} "
                f"(deadline {c.recovery_deadline_s}), peak {c.peak_m:.3f} m, "
                f"reachable {c.reachable}"
            )
    if json_path is not None:
        print(f"json: {json_path}")


if __name__ == "__main__":
    main()
