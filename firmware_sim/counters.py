"""What the ECU counts: faults on the bus and the monitors' trips are counted, never raised.

In a module of its own so that the ECU and its monitors (which count into it) share it
without importing each other."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["EcuCounters"]


@dataclass
class EcuCounters:
    """What the ECU saw; faults on the bus are counted, never raised."""

    control_cycles: int = 0
    accepted: dict[str, int] = field(default_factory=dict)  # message name -> frames used
    rejected: dict[str, int] = field(default_factory=dict)  # "Msg:reason" -> frames
    ignored_frames: int = 0  # ids the ECU does not receive
    output_limited_cycles: int = 0
    overruns: int = 0  # control cycles skipped because the task ran a period or more late
    diagnostics_clipped: int = 0  # status values saturated at their DBC range
    #: Times each monitor tripped (Fault name -> count), and FAILSAFE entries.
    faults: dict[str, int] = field(default_factory=dict)
    failsafe_entries: int = 0
    resets: int = 0  # RESET frames accepted
    #: With a tank model: the largest |level - model| compared while no fault was set, m
    model_residual_max_m: float = 0.0
    #: fixed point only: values clamped to the format's range, by where (see FixedPid)
    fixed_point_saturated: dict[str, int] = field(default_factory=dict)
