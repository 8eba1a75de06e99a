"""The paper's cases and its printed Table I (the figures we compare against)."""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["PAPER_CASES", "SETPOINT_M", "PaperCase"]

#: The paper's reference: a unit step of the level, in metres.
SETPOINT_M = 1.0


@dataclass(frozen=True)
class PaperCase:
    """A controller of Table I (or the open loop) and the figures the paper prints for it."""

    name: str
    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    open_loop: bool = False
    #: Table I: rise time (s), settling time (s), overshoot (%), steady-state value.
    #: The open loop is not in Table I; the text says it settles at 50 %.
    paper: tuple[float | None, float | None, float | None, float] = (None, None, None, 0.5)

    def paper_dict(self) -> dict[str, float | None]:
        keys = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state")
        return dict(zip(keys, self.paper))

    def gains_dict(self) -> dict[str, float]:
        return {} if self.open_loop else {"kp": self.kp, "ki": self.ki, "kd": self.kd}


PAPER_CASES: tuple[PaperCase, ...] = (
    PaperCase("Open loop", open_loop=True),
    PaperCase("P 10", kp=10, paper=(0.228, 2.95, 47.2, 0.832)),
    PaperCase("PI 10/10", kp=10, ki=10, paper=(0.237, 4.64, 49.2, 1.0)),
    PaperCase("PD 10/5", kp=10, kd=5, paper=(0.1, 0.537, 20.5, 0.832)),
    PaperCase("PID 12/15/3", kp=12, ki=15, kd=3, paper=(0.17, 0.81, 4.45, 1.0)),
    PaperCase("PID 9/15/2", kp=9, ki=15, kd=2, paper=(0.233, 1.39, 3.24, 1.0)),
)
