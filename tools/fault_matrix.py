"""The README's fault matrix: the paper's five controllers under every fault, as Markdown.

    .venv/bin/python tools/fault_matrix.py

The matrix is ``hilbench.fault_matrix`` (the test ``tests/test_fault_matrix.py`` asserts the
same cells). Prints the table, then one line per cell that missed its deadline or overflowed.
"""

from __future__ import annotations

from hilbench.fault_matrix import markdown_table, run_matrix


def main() -> None:
    cells = run_matrix()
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


if __name__ == "__main__":
    main()
