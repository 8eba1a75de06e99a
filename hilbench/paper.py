"""The paper's cases and its printed Table I (the figures we compare against), and the
cases as bench runs (``paper_scenarios``, ``run_paper``: what ``hilbench paper`` runs)."""

from __future__ import annotations

from concurrent.futures import Executor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from .pool import bounded, running
from .settings import PRESETS, Scenario

if TYPE_CHECKING:
    from .scenario import RunResult

# The runs (``.scenario``: numpy, python-can, cantools) are imported by the functions that
# run them: ``PAPER_CASES`` is the choices of ``hilbench margin --controller``, which its
# ``--help`` lists.

__all__ = ["PAPER_CASES", "SETPOINT_M", "PaperCase", "log_path", "paper_scenarios", "run_paper"]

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


def paper_scenarios(base: Scenario | None = None) -> list[Scenario]:
    """The paper's cases on ``base`` (default: the ``paper`` preset): each case's name,
    gains and mode, a unit step."""
    base = Scenario().with_settings(PRESETS["paper"]) if base is None else base
    return [
        base.with_settings(
            [
                ("name", case.name),
                ("ecu.kp", case.kp),
                ("ecu.ki", case.ki),
                ("ecu.kd", case.kd),
                ("run.open_loop", case.open_loop),
                ("run.setpoint_m", SETPOINT_M),
            ]
        )
        for case in PAPER_CASES
    ]


def _run_one(job: tuple[Scenario, Path]) -> RunResult:
    scenario, log = job
    from .scenario import run_scenario

    with running():
        return run_scenario(scenario, log)


def log_path(out: Path, scenario: Scenario) -> Path:
    """Where ``run_paper`` writes the log of ``scenario``: ``out/runs/<slug>.log`` (the
    suffix ``log.format``'s)."""
    from .scenario import slug

    return scenario.log.path(out / "runs", slug(scenario.label))


def run_paper(
    scenarios: list[Scenario],
    out: Path,
    *,
    executor: Executor | None = None,
    window: int = 2,
) -> list[RunResult]:
    """Run the cases (in ``executor`` if given), logs under ``out/runs/``, results in order.

    At most ``window`` runs are handed to the executor at a time (``hilbench.pool.bounded``).
    """
    jobs = [(s, log_path(out, s)) for s in scenarios]
    if executor is None:
        return [_run_one(job) for job in jobs]
    results: list[RunResult | None] = [None] * len(jobs)
    for index, result in bounded(executor, _run_one, jobs, window):
        results[index] = result
    return [r for r in results if r is not None]
