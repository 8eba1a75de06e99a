"""One module per CLI subcommand, each with ``add_subparser(subparsers)`` (cantools' pattern).

The list is explicit (no discovery by directory listing): add a module here to add a command.
"""

from . import (
    dbc,
    diff,
    dump,
    gateway,
    margin,
    metrics,
    paper,
    replay,
    report,
    run,
    scenario,
    sweep,
    tune,
)

COMMANDS = (
    paper,
    run,
    scenario,
    sweep,
    margin,
    tune,
    gateway,
    dbc,
    metrics,
    dump,
    replay,
    diff,
    report,
)

__all__ = ["COMMANDS"]
