"""hilbench: a hardware-in-the-loop bench over CAN for the paper's water-level PID loop.

The harness: virtual-time runtime, the tester node, recording, metrics, the continuous
reference and the CLI. The nodes it drives live in ``firmware_sim`` (the pump ECU) and
``plant_sim`` (the tank); the frames between them in ``dbc/pump.dbc`` and its codec
``pump_dbc``.
"""

from .errors import BenchError, BusOpenError, ConfigError, DbcError, RuntimeFault
from .metrics import PAPER_CRITERIA, Criteria, StepMetrics, step_metrics
from .runtime import Node, VirtualRuntime
from .scenario import RunResult, Scenario, run_scenario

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
