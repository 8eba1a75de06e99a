"""hilbench: a hardware-in-the-loop bench over CAN for the paper's water-level PID loop.

The harness: virtual-time runtime, the tester node, recording, metrics, the continuous
reference and the CLI. The nodes it drives live in ``firmware_sim`` (the pump ECU) and
``plant_sim`` (the tank); the frames between them in ``dbc/pump.dbc`` and its codec
``pump_dbc``.
"""

from typing import TYPE_CHECKING

from nodekit.lazy import lazy_getattr

from .errors import BenchError, BusOpenError, ConfigError, DbcError, RuntimeFault

if TYPE_CHECKING:
    from .metrics import PAPER_CRITERIA, Criteria, StepMetrics, step_metrics
    from .runtime import Node, VirtualRuntime
    from .scenario import RunResult, Scenario, run_scenario

#: The public names of the heavy modules, imported when first used: ``import hilbench``
#: (and the ``hilbench`` command's start) then loads no numpy, scipy or cantools, so a
#: Ctrl-C while the command starts lands inside ``hilbench.cli.main``, which says it in
#: one line, rather than in a module import, which would print a traceback.
_LAZY = {
    "PAPER_CRITERIA": "metrics",
    "Criteria": "metrics",
    "StepMetrics": "metrics",
    "step_metrics": "metrics",
    "Node": "runtime",
    "VirtualRuntime": "runtime",
    "RunResult": "scenario",
    "Scenario": "scenario",
    "run_scenario": "scenario",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


__version__ = "0.1.0"

__all__ = [
    "PAPER_CRITERIA",
    "BenchError",
    "BusOpenError",
    "ConfigError",
    "Criteria",
    "DbcError",
    "Node",
    "RunResult",
    "RuntimeFault",
    "Scenario",
    "StepMetrics",
    "VirtualRuntime",
    "run_scenario",
    "step_metrics",
]
