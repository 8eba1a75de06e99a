"""The pump's power stage, between the voltage frames and the armature: the motor's supply,
which clips the command, and the driver's watchdog, which switches the motor off when the
frames stop. Neither knows the bus or the tank: the plant node tells it each accepted
command and the instants, and applies the voltage it returns."""

from __future__ import annotations

from typing import TYPE_CHECKING

from .counters import PlantCounters

if TYPE_CHECKING:
    from .config import ActuatorConfig

__all__ = ["NEVER_NS", "PowerStage"]

NEVER_NS = 2**62  #: an instant no run reaches, ns: a schedule that is off


class PowerStage:
    """The supply and the driver's watchdog, as ``actuator`` says (``plant_sim.config``
    checks its values); ``counters`` is where the clipping and the switch-offs are counted.

    ``supply_v = (min, max)``: the motor's supply. The armature gets the commanded voltage
    clipped to ``[min, max]`` (the model between frames stays linear: the clipped voltage is
    held). ``min = 0`` is a pump that cannot run backwards: a negative command applies 0 V.
    The range must hold 0 V (the supply can be switched off, and the motor is at rest with
    0 V before the first frame). None: any command applies.

    ``timeout_s``: the pump driver's watchdog, as a real power stage has one. When no
    accepted voltage frame (one that passed the E2E check) has been applied for longer than
    the timeout after the last one, the driver applies 0 V from exactly ``t_last + timeout``
    (to the ns; a frame at that very instant is in time), through the supply if there is
    one, at the tank's limits too; counted in ``counters.voltage_timeouts`` and
    ``voltage_timeout_at_s``. It arms at the first accepted frame (the motor is at 0 V
    before), and the next accepted frame applies at once. It is the driver's, not the CAN
    node's: it survives the node's ``reboot``. None (the default): the last voltage is held
    forever."""

    def __init__(self, actuator: ActuatorConfig, counters: PlantCounters) -> None:
        self.supply_v = actuator.supply_v
        self.commanded_v = 0.0  #: the voltage the last accepted frame asked for, V
        self._cut_v = 0.0  # commanded - applied, of the command being held
        self._cut_since_ns = 0  # from when the supply counters are not yet accounted for
        self._clipped_ns = 0
        self.voltage_timeout_s = voltage_timeout_s = actuator.timeout_s
        # The watchdog in ns: off_ns is the instant it switches off (NEVER_NS: not armed),
        # each accepted frame sets it to its own instant + _timeout_ns. Off (None),
        # _timeout_ns is NEVER_NS, so off_ns never falls within a run and the frame path has
        # no extra branch.
        self._timeout_ns = NEVER_NS if voltage_timeout_s is None else round(voltage_timeout_s * 1e9)
        #: The instant the watchdog switches the motor off, ns (NEVER_NS: not armed).
        self.off_ns = NEVER_NS
        self._counters = counters

    def command(self, commanded: float, t_ns: int) -> float:
        """An accepted frame's ``commanded`` voltage, applied from ``t_ns`` on: the voltage
        the armature gets (clipped to the supply; counted), and the watchdog re-armed."""
        if self.supply_v is None:
            applied = self.commanded_v = commanded
        else:
            self.account(t_ns)  # the previous command's hold ends here
            lo, hi = self.supply_v
            applied = min(max(commanded, lo), hi)
            self.commanded_v = commanded
            self._cut_v = commanded - applied
            self._counters.supply_clipped_frames += applied != commanded
        self.off_ns = t_ns + self._timeout_ns
        return applied

    def account(self, t_ns: int) -> None:
        """Add the hold since the last account to the supply counters (up to ``t_ns``)."""
        if self.supply_v is None:
            return
        held_ns = t_ns - self._cut_since_ns
        self._cut_since_ns = t_ns
        if held_ns <= 0 or self._cut_v == 0.0:
            return
        c = self._counters
        self._clipped_ns += held_ns
        c.supply_clipped_s = self._clipped_ns * 1e-9
        if self._cut_v > 0:
            c.supply_cut_high_v_s += self._cut_v * held_ns * 1e-9
        else:
            c.supply_cut_low_v_s -= self._cut_v * held_ns * 1e-9

    def disarm(self) -> int:
        """The watchdog's instant (the plant advances to it), disarmed until the next
        accepted frame."""
        off_ns, self.off_ns = self.off_ns, NEVER_NS
        return off_ns

    def switched_off(self, off_ns: int) -> None:
        """The watchdog switched the motor off at ``off_ns`` (the plant's time): 0 V from
        then on, through the supply's counters (0 V is never cut); counted."""
        self.account(off_ns)  # the command's hold ends here
        self._cut_v = 0.0
        c = self._counters
        c.voltage_timeouts += 1
        c.voltage_timeout_at_s.append(off_ns / 1e9)  # (the float nearest the ns instant)
