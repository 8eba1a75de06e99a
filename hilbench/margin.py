"""How far each controller is from failing the paper's criteria: ``hilbench margin``.

For one setting at a time (the ECU period, the wire's latency per frame, the level
sensor's resolution) the search finds the largest value for which the bench run still
meets the paper's design criteria, starting from a base scenario that meets them:

1. **scan**: from the base value, multiply by ``growth`` (2) until a run fails or the
   search limit is reached. (The latency starts from ``tolerance``, since its base is 0.)
2. **bisect** between the last passing and the first failing value until the bracket is
   within the tolerance: relative for the period and the resolution (the bracket's ends
   differ by at most ``rel_tol``), absolute for the latency.
3. **check**: ``verify`` more runs, evenly spaced between the base and the passing end,
   must pass too. Bisection assumes the verdict changes once; a failure among these says
   it does not: the result is marked ``monotonic: False``, the failing end moves down to
   the smallest failing value seen, and steps 2-3 repeat below it (at most ``MAX_ROUNDS``
   times). So the reported margin is conservative: every run tried at or below it passed.
   Runs between those tried are not checked: a narrow failing window can hide there.

The latency is the wire's ``wire.latency_s``, the delay every frame gets before it
competes for the bus, as a value of that setting: the base scenario's own wire latency
included (0 without a wire), not an amount added to it. Each frame gets it, the level
frame on its way to the ECU and the voltage command on its way to the plant, so the loop's
sensor-to-actuator delay (``hilbench.predict.LoopTiming.delay_ns``) grows by about twice
it, plus the wait for the ECU's next control cycle (at the paper preset's 1 ms ECU: 0 ms
of delay at 0, 2 ms at 1 ms, 5.5 ms at 2.5 ms).

The result is a bracket ``[passes, fails]``: a run at ``passes`` met the criteria, a run at
``fails`` did not (and which criterion it missed). Both are bench runs, not interpolations;
every run is a full virtual-time bench run, with the log thrown away.
"""

from __future__ import annotations

import contextlib
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ConfigError
from .metrics import PAPER_CRITERIA, Criteria
from .settings import Scenario, scenario_database

__all__ = [
    "MAX_STEPS",
    "MAX_VERIFY",
    "PARAMETERS",
    "MarginParameter",
    "MarginResult",
    "find_margin",
]


@dataclass(frozen=True)
class MarginParameter:
    """One setting a margin is searched over."""

    name: str  #: as the command line names it
    label: str  #: a column title
    meaning: str  #: what the value is, one line (the JSON's ``meaning``)
    unit: str  #: display unit
    scale: float  #: SI value x scale = display value
    limit: float  #: search no further than this (SI)
    relative: bool  #: tolerance relative (True) or absolute in SI units (False)
    default_tol: float
    #: the base value of a scenario, and a copy of a scenario with another value
    get: Callable[[Scenario], float]
    set: Callable[[Scenario, float], Scenario]
    #: values closer than this are the same run (the setter rounds to it), SI; 0: none
    quantum: float = 0.0


def _get_period(s: Scenario) -> float:
    if s.ecu.period_s is None:
        raise ConfigError("margin on the ECU period needs an explicit --ecu-period")
    return s.ecu.period_s


def _set_period(s: Scenario, value: float) -> Scenario:
    """The ECU period; sensors that follow it (``Scenario.sensor_periods_s``) follow."""
    value = round(value * 1e9) * 1e-9  # the nodes' schedules are integer nanoseconds
    return s.with_settings([("ecu.period_s", value)])


def _get_latency(s: Scenario) -> float:
    return 0.0 if s.wire is None else s.wire.latency_s


def _set_latency(s: Scenario, value: float) -> Scenario:
    """The wire's latency per frame (absolute: it replaces the base's own); a scenario
    without a wire gets a pure latency (the wire's defaults: no bitrate, frames take no
    time), so nothing else changes."""
    return s.with_settings([("wire.latency_s", round(value * 1e9) * 1e-9)])


def _get_resolution(s: Scenario) -> float:
    db = scenario_database(s)
    return float(db.get_message_by_name("TankLevel").get_signal_by_name("Level").scale)


def _set_resolution(s: Scenario, value: float) -> Scenario:
    """The level signal's scale on the bus: a DBC derived with ``resolutions`` (its range
    kept, its length the fewest bits that hold it; see ``hilbench.dbc.derive_dbc``)."""
    return s.with_settings([("dbc.resolutions", {**dict(s.dbc.resolutions), "Level": value})])


PARAMETERS: dict[str, MarginParameter] = {
    p.name: p
    for p in (
        MarginParameter(
            "period",
            "ECU period",
            "the ECU's control period (ecu.period_s), s; sensors that follow it follow",
            "ms",
            1e3,
            1.0,
            True,
            0.02,
            _get_period,
            _set_period,
            1e-9,
        ),
        MarginParameter(
            "latency",
            "wire latency per frame",
            "the wire's latency on every frame (wire.latency_s), s, the base's included: the "
            "level frame and the voltage command each get it, so the loop's delay grows by "
            "about twice it",
            "ms",
            1e3,
            1.0,
            False,
            1e-5,
            _get_latency,
            _set_latency,
            1e-9,
        ),
        MarginParameter(
            "resolution",
            "level resolution",
            "the scale of the TankLevel.Level signal on the bus (dbc.resolutions), m",
            "mm",
            1e3,
            0.5,
            True,
            0.05,
            _get_resolution,
            _set_resolution,
        ),
    )
}


@dataclass
class Trial:
    """One bench run of the search."""

    value: float
    meets: bool
    failed: list[str]  #: the criteria it missed


@dataclass
class MarginResult:
    """The bracket for one controller and one parameter (SI units)."""

    controller: str
    parameter: str
    base: float
    tolerance: float
    passes: float | None  #: largest value that met the criteria (None: not even the base)
    fails: float | None  #: smallest value found that did not (None: none up to the limit)
    failed: list[str]  #: what the run at ``fails`` (or at the base) missed
    monotonic: bool
    trials: list[Trial] = field(default_factory=list)
    #: why the search stopped short of the tolerance (``MAX_STEPS`` runs of a scan or a
    #: bisection, or the bracket as narrow as the values can be), None: it reached it
    stopped: str | None = None

    @property
    def runs(self) -> int:
        return len(self.trials)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``parameter`` (``period``, ``latency``, ``resolution``) and its
        ``meaning`` (``MarginParameter.meaning``: for ``latency``, the wire's latency per
        frame, not an amount added to the base's); ``base``, ``tolerance``, ``passes``,
        ``fails`` in SI units (s, m); ``failed``: the criteria the run at ``fails`` missed."""
        return {
            "controller": self.controller,
            "parameter": self.parameter,
            "meaning": PARAMETERS[self.parameter].meaning if self.parameter in PARAMETERS else None,
            "base": self.base,
            "tolerance": self.tolerance,
            "passes": self.passes,
            "fails": self.fails,
            "failed": self.failed,
            "monotonic": self.monotonic,
            "runs": self.runs,
            "stopped": self.stopped,
            "trials": [
                {"value": t.value, "meets": t.meets, "failed": t.failed} for t in self.trials
            ],
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> MarginResult:
        """The result ``to_dict`` wrote (``runs`` is the number of trials, not stored)."""
        fields = {k: v for k, v in data.items() if k not in ("runs", "trials", "meaning")}
        return cls(**fields, trials=[Trial(**t) for t in data.get("trials", [])])


#: How often a bracket is searched again after a verification run failed below it.
MAX_ROUNDS = 4
#: The most runs one scan or one bisection makes. Doubling from the smallest tolerance a
#: float has to the limit takes about 1,100 runs and halving a bracket to a 1e-300
#: tolerance as many: past this the search stops and says so. 60 halvings narrow any
#: bracket of floats to its last bit; 60 doublings scan 18 decades.
MAX_STEPS = 60
#: The most verification runs a round may ask for (``verify``): each is a bench run.
MAX_VERIFY = 100


def _close(lo: float, hi: float, tol: float, relative: bool) -> bool:
    return (hi - lo) <= (tol * hi if relative else tol)


def _bench_run(scenario: Scenario, log: Path) -> Any:
    """``run_scenario``, imported when a search runs: ``PARAMETERS`` is read by
    ``hilbench margin --help``, which imports no numerics."""
    from .scenario import run_scenario

    return run_scenario(scenario, log)


def find_margin(
    base: Scenario,
    parameter: MarginParameter,
    *,
    tolerance: float | None = None,
    criteria: Criteria = PAPER_CRITERIA,
    growth: float = 2.0,
    verify: int = 3,
    run: Callable[[Scenario, Path], Any] = _bench_run,
) -> MarginResult:
    """Search the largest value of ``parameter`` for which ``base`` still meets ``criteria``."""
    if not 0 <= verify <= MAX_VERIFY:
        raise ConfigError(f"verify must be from 0 to {MAX_VERIFY} runs, got {verify!r}")
    tol = parameter.default_tol if tolerance is None else tolerance
    if not (math.isfinite(tol) and tol > 0) or (parameter.relative and tol >= 1):
        need = "in (0, 1)" if parameter.relative else "a positive number"
        raise ConfigError(f"tolerance for {parameter.name} must be {need}, got {tol!r}")
    start = parameter.get(base)
    trials: list[Trial] = []
    # The runs' logs are thrown away: none is written (a temporary file named after an
    # interruption would be gone already).
    with contextlib.nullcontext(Path(os.devnull)) as log:

        def trial(value: float) -> Trial:
            result = run(parameter.set(base, value) if value != start else base, log)
            check = criteria.check(result.bench, base.run.setpoint_m)
            t = Trial(value, all(check.values()), [k for k, ok in check.items() if not ok])
            trials.append(t)
            return t

        first = trial(start)
        result = MarginResult(
            base.label, parameter.name, start, tol, None, None, first.failed, True, trials
        )
        if not first.meets:
            return result
        lo: float = start
        hi: float | None = None
        value = start * growth if start > 0 else max(tol, parameter.quantum)
        scans = 0
        while hi is None and lo < parameter.limit:
            if scans == MAX_STEPS:
                result.stopped = (
                    f"the scan stopped after {MAX_STEPS} runs at {lo:g} (limit "
                    f"{parameter.limit:g}): no failure found yet"
                )
                break
            scans += 1
            value = min(value, parameter.limit)
            t = trial(value)
            if t.meets:
                lo, value = value, value * growth
            else:
                hi, result.failed = value, t.failed
        for _ in range(MAX_ROUNDS):
            if hi is not None:
                steps = 0
                while not _close(lo, hi, tol, parameter.relative):
                    mid = math.sqrt(lo * hi) if parameter.relative and lo > 0 else (lo + hi) / 2
                    if not lo < mid < hi or hi - lo <= parameter.quantum:
                        # The tolerance is finer than the values: a float (or, for times,
                        # the nodes' whole nanoseconds) has nothing between the ends.
                        result.stopped = (
                            f"the bracket [{lo:.12g}, {hi:.12g}] is as narrow as the values can be "
                            f"({'whole nanoseconds' if parameter.quantum else 'float resolution'}"
                            f"), wider than the tolerance {tol:g}"
                        )
                        break
                    if steps == MAX_STEPS:
                        result.stopped = (
                            f"the bisection stopped after {MAX_STEPS} runs at [{lo:.12g}, "
                            f"{hi:.12g}], wider than the tolerance {tol:g}"
                        )
                        break
                    steps += 1
                    t = trial(mid)
                    if t.meets:
                        lo = mid
                    else:
                        hi, result.failed = mid, t.failed
            below = [trial(v) for v in _between(start, lo, verify)]
            failing = [t for t in below if not t.meets]
            if not failing:
                break
            # The verdict changed more than once: the margin ends at the first failure seen,
            # and the bracket is searched again below it.
            result.monotonic = False
            first = min(failing, key=lambda t: t.value)
            hi, result.failed = first.value, first.failed
            lo = max(t.value for t in trials if t.meets and t.value < hi)
        result.passes, result.fails = lo, hi
        return result


def _between(start: float, end: float, n: int) -> list[float]:
    """``n`` values evenly spaced strictly between ``start`` and ``end``."""
    return [start + (end - start) * k / (n + 1) for k in range(1, n + 1) if end > start]
