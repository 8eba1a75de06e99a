"""What the plant counts: faults on the bus are counted, never raised.

In a module of its own so that the plant's node and its power stage (which counts the
supply's clipping and the watchdog into it) share it without importing each other."""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["PlantCounters"]


@dataclass
class PlantCounters:
    """What the plant saw on the bus; faults are counted, never raised."""

    voltage_frames: int = 0
    rejected: dict[str, int] = field(default_factory=dict)  # E2E status -> count
    ignored_frames: int = 0  # frames of ids the plant does not receive
    sensor_clipped: int = 0  # samples outside the DBC range of their signal, or the ADC's
    overruns: int = 0  # sensor samples skipped because the plant ran a period or more late
    #: With a supply (``actuator.supply_v``): voltage frames whose command lay outside it,
    #: the time a clipped command was held, and the volt-seconds the supply cut away above
    #: its maximum and below its minimum (the integral of |commanded - applied|).
    supply_clipped_frames: int = 0
    supply_clipped_s: float = 0.0
    supply_cut_high_v_s: float = 0.0
    supply_cut_low_v_s: float = 0.0
    #: With a tank height (``tank.height_m``): the water that spilled over the top (m^3),
    #: and the time the tank was full and spilling. With ``tank.floor``: the time the tank
    #: was empty while the pump ran backwards or stood (the level held at 0).
    spilled_m3: float = 0.0
    overflow_s: float = 0.0
    empty_s: float = 0.0
    #: With a driver watchdog (``actuator.timeout_s``): the times it switched the motor off
    #: (no accepted voltage frame for the timeout), and the instants it did, s.
    voltage_timeouts: int = 0
    voltage_timeout_at_s: list[float] = field(default_factory=list)

    def reject(self, reason: str) -> None:
        self.rejected[reason] = self.rejected.get(reason, 0) + 1
