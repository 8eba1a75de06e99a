"""The simulated pump ECU: the PID and the application around it, as it would be flashed.

``firmware_sim`` never imports ``plant_sim`` or ``hilbench``: it meets the plant on the bus.
"""

from .ecu import (
    LATCHED,
    EcuConfig,
    EcuCounters,
    EcuState,
    Fault,
    Mode,
    PumpEcu,
    TankModel,
    voltage_limits,
)
from .fixed_pid import FixedPid, QFormat
from .pid import DerivativeOn, Pid, PidTerms

__all__ = [
    "LATCHED",
    "DerivativeOn",
    "EcuConfig",
    "EcuCounters",
    "EcuState",
    "Fault",
    "FixedPid",
    "Mode",
    "Pid",
    "PidTerms",
    "PumpEcu",
    "QFormat",
    "TankModel",
    "voltage_limits",
]
