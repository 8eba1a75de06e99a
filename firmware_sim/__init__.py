"""The simulated pump ECU: the PID and the application around it, as it would be flashed.

``firmware_sim`` never imports ``plant_sim`` or ``hilbench``: it meets the plant on the bus.
"""

from typing import TYPE_CHECKING

from nodekit.lazy import lazy_getattr

if TYPE_CHECKING:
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

#: The public names, imported when first used (as ``hilbench``'s): ``import firmware_sim``,
#: or one light submodule of it, then brings no python-can, cantools or cryptography, so a
#: command's ``--help`` that needs only the settings model stays quick.
_LAZY = {
    "EcuCounters": "counters",
    "DEFAULT_PHASE_S": "ecu",
    "EcuConfig": "ecu",
    "Mode": "ecu",
    "PumpEcu": "ecu",
    "resolve_timing": "ecu",
    "FixedPid": "fixed_pid",
    "QFormat": "fixed_pid",
    "LATCHED": "monitors",
    "EcuState": "monitors",
    "Fault": "monitors",
    "MonitorConfig": "monitors",
    "Monitors": "monitors",
    "TankModel": "monitors",
    "DerivativeOn": "pid",
    "Pid": "pid",
    "PidTerms": "pid",
}


__getattr__ = lazy_getattr(__name__, _LAZY)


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
