"""The simulated pump ECU: the PID and the application around it, as it would be flashed.

``firmware_sim`` never imports ``plant_sim`` or ``hilbench``: it meets the plant on the bus.
"""

from .counters import EcuCounters
from .ecu import (
    DEFAULT_PHASE_S,
    EcuConfig,
    Mode,
    PumpEcu,
    resolve_timing,
)
from .fixed_pid import FixedPid, QFormat
from .monitors import LATCHED, EcuState, Fault, MonitorConfig, Monitors, TankModel
from .pid import DerivativeOn, Pid, PidTerms

__all__ = [
    "DEFAULT_PHASE_S",
    "LATCHED",
    "DerivativeOn",
    "EcuConfig",
    "EcuCounters",
    "EcuState",
    "Fault",
    "FixedPid",
    "Mode",
    "MonitorConfig",
    "Monitors",
    "Pid",
    "PidTerms",
    "PumpEcu",
    "QFormat",
    "TankModel",
    "resolve_timing",
]
