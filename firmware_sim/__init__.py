"""The simulated pump ECU: the PID and the application around it, as it would be flashed.

``firmware_sim`` never imports ``plant_sim`` or ``hilbench``: it meets the plant on the bus.
"""

from .ecu import EcuConfig, EcuCounters, EcuState, Mode, PumpEcu, voltage_limits
from .fixed_pid import FixedPid, QFormat
from .pid import DerivativeOn, Pid, PidTerms

__all__ = [
    "DerivativeOn",
    "EcuConfig",
    "EcuCounters",
    "EcuState",
    "FixedPid",
    "Mode",
    "Pid",
    "PidTerms",
    "PumpEcu",
    "QFormat",
    "voltage_limits",
]
