"""PID gains that meet the design criteria on the bench's own timing: ``hilbench tune``.

The paper's gains meet its criteria in continuous time; on a bus (a 10 ms ECU, a latency, a
24 V pump) they may not. ``tune`` searches the gains ``(kp, ki, kd)`` within bounds for the
ones that meet the criteria with the largest margin, on the scenario as given.

**The objective.** For a step response with figures ``settling``, ``overshoot`` and
``error`` (the steady-state error, a fraction of the step) and criteria ``S``, ``O``, ``E``
(met when each figure is below its limit, ``hilbench.metrics.Criteria``), each criterion's
normalised slack is ``(limit - figure) / limit``: 1 for a perfect figure, 0 on the limit,
negative when it fails. The search maximises the smallest of the three,

    margin(kp, ki, kd) = min((S - settling) / S, (O - overshoot) / O, (E - error) / E),

so the gains met every criterion exactly when ``margin > 0``, and the winner is the one
whose worst criterion is furthest from failing.

*Graded where it fails.* A failing slack enters the objective compressed, ``-log(1 - s)``
for ``s < 0`` (the same order, the same value near 0), not cut off: a candidate that
overshoots by 60 times the limit is still worse than one at 20 times, so a population that
fails everywhere still has a slope to follow. (Cutting failing slacks off at a floor made
the objective flat where every candidate fails by much, and differential evolution's
``tol`` then stopped the search after its first generation.) A figure that does not exist
(``None``, NaN or infinite: a loop that never settles, gains the ECU refuses) counts as
``FLOOR``, below every graded value.

*Margin on the bench's timing, not only the ideal one* (``robust_latency_s``). The nominal
timing is the best case: on a bus, frames come a little late, and at a task that runs at
the sampling instant any lateness makes the ECU use a sample one period older. A winner
that is best on the nominal timing alone can lose most of its slack there (at a 10 ms ECU
the nominal optimum's overshoot goes from 0.93 % to 3.5 % with 0.5 ms of latency). So
each candidate is also evaluated with ``robust_latency_s`` more wire latency on every
frame, and each criterion's slack is the worse of the two runs: the winner has margin on
each criterion in both. ``meets`` is judged on the nominal run.

**The optimiser** is scipy's: ``scipy.optimize.differential_evolution`` (``rng`` = the
seed, ``updating='deferred'``, the given gains in the first generation where they are
within the bounds), then, unless told not to, ``scipy.optimize.minimize`` (Nelder-Mead
within the bounds) from its best. Every candidate's gains are rounded to ``DIGITS``
significant digits before they are evaluated. The same seed gives the same gains, whatever
the number of workers: a generation is evaluated as a whole and its results kept in order.

**Each candidate** is evaluated exactly: by the discrete-time prediction
(``hilbench.predict``, about 3 ms at a 10 ms period) where it applies to that candidate,
else by a virtual-time bench run (``hilbench.scenario.run_scenario``, 0.2-1 s). Where the
prediction applies to the scenario's own gains the search is *by prediction* and gets the
larger budget; otherwise (a supply or limits that clip, quantisation, faults, jitter) it is
*by bench runs*, with a smaller budget (``BUDGETS``). Both give the bench's figures
(they agree to 1e-4 where both apply: ``tests/test_predict.py``), so the search can mix
them; the result counts which was used.
"""

from __future__ import annotations

import dataclasses
import math
import tempfile
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nodekit.settings import nonnegative, positive, setting, validate, whole

from .errors import BenchError
from .metrics import PAPER_CRITERIA, Criteria, StepMetrics
from .pool import running
from .settings import Scenario

# numpy, scipy and the bench's runs are imported by the functions that search and run:
# ``TuneConfig`` is the options of ``hilbench tune``, whose ``--help`` imports no numerics.

__all__ = [
    "BUDGETS",
    "CRITERIA",
    "FLOOR",
    "ROBUST_LATENCY_S",
    "GAINS",
    "Candidate",
    "TuneConfig",
    "TuneResult",
    "evaluate_gains",
    "slacks",
    "tune",
    "with_gains",
]

GAINS = ("kp", "ki", "kd")
#: The criteria, in the order reports list them.
CRITERIA = ("settling_time_s", "overshoot_pct", "steady_state_error")
#: The objective's value of a slack whose figure does not exist: below every graded value
#: (``-log(1 - s)`` is -92 for a figure 1e40 times its limit).
FLOOR = -100.0
#: Where not set: the extra wire latency per frame each candidate is also judged with, s.
ROBUST_LATENCY_S = 0.001
#: (popsize, maxiter) where not set: by prediction (ms a candidate), by bench runs (s).
BUDGETS = {"prediction": (15, 60), "bench": (5, 8)}
#: Evaluations the polish may spend (Nelder-Mead runs one at a time).
POLISH_EVALS = {"prediction": 200, "bench": 30}
#: Every candidate's gains are rounded to this many significant digits before they are
#: evaluated: the winner is then exactly what is printed and verified (what a user types
#: into ``hilbench run``), not a neighbour of it. (The largest margin often lies where a
#: response just touches the settling band, and a change in the fifth digit can move the
#: settling time by a third.)
DIGITS = 4
EVALUATE = ("auto", "bench")


def _bounds(value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = value
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo < hi):
        raise ValueError(f"must be LO,HI with 0 <= LO < HI, got {lo:g},{hi:g}")
    return value


def _evaluate(value: str) -> str:
    if value not in EVALUATE:
        raise ValueError(f"must be one of {', '.join(EVALUATE)}, got {value!r}")
    return value


@dataclass(frozen=True)
class TuneConfig:
    """What ``tune`` searches and how: the bounds, the optimiser's budget, the criteria."""

    kp_bounds: tuple[float, float] = setting(
        (0.0, 50.0), "the proportional gain's search range, V/m", check=_bounds
    )
    ki_bounds: tuple[float, float] = setting(
        (0.0, 50.0), "the integral gain's search range, V/(m s)", check=_bounds
    )
    kd_bounds: tuple[float, float] = setting(
        (0.0, 10.0), "the derivative gain's search range, V s/m", check=_bounds
    )
    seed: int = setting(1, "the search's seed: the same seed, the same gains", check=whole(0))
    popsize: int | None = setting(
        None,
        "candidates per generation, per gain (scipy's popsize); none: "
        f"{BUDGETS['prediction'][0]} by prediction, {BUDGETS['bench'][0]} by bench runs",
        check=whole(1),
    )
    maxiter: int | None = setting(
        None,
        "generations at most (scipy's maxiter); none: "
        f"{BUDGETS['prediction'][1]} by prediction, {BUDGETS['bench'][1]} by bench runs",
        check=whole(1),
    )
    tol: float = setting(
        0.01,
        "stop when the population's objectives spread less than this, relative (scipy's tol)",
        check=positive,
    )
    polish: bool = setting(
        True,
        "polish the best with scipy.optimize.minimize (Nelder-Mead, at most "
        f"{POLISH_EVALS['prediction']} evaluations by prediction, "
        f"{POLISH_EVALS['bench']} by bench runs)",
    )
    evaluate: str = setting(
        "auto",
        "auto: each candidate by the prediction where it applies, else a bench run; "
        "bench: bench runs only",
        check=_evaluate,
    )
    robust_latency_s: float = setting(
        ROBUST_LATENCY_S,
        "each candidate is also judged with this much more wire latency on every frame, and "
        "each criterion's slack is the worse of the two runs, s; 0: the nominal timing only",
        check=nonnegative,
    )
    criteria: Criteria = setting(doc="the design criteria", factory=Criteria)

    def __post_init__(self) -> None:
        validate(self)

    def bounds(self) -> list[tuple[float, float]]:
        return [self.kp_bounds, self.ki_bounds, self.kd_bounds]


def with_gains(scenario: Scenario, gains: Sequence[float]) -> Scenario:
    """``scenario`` with the PID gains ``(kp, ki, kd)``, named after them."""
    kp, ki, kd = (float(g) for g in gains)
    ecu = dataclasses.replace(scenario.ecu, kp=kp, ki=ki, kd=kd)
    return dataclasses.replace(scenario, name=None, ecu=ecu)


def _finite(value: Any) -> float | None:
    ok = isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
    return float(value) if ok else None


def figures(m: StepMetrics | None, target: float) -> dict[str, float | None]:
    """The three figures the criteria judge; ``None`` where one does not exist."""
    if m is None:
        return dict.fromkeys(CRITERIA)
    try:
        error = m.steady_state_error(target)
    except (TypeError, ValueError):  # a steady state that does not exist
        error = None
    return {
        "settling_time_s": _finite(getattr(m, "settling_time_s", None)),
        "overshoot_pct": _finite(getattr(m, "overshoot_pct", None)),
        "steady_state_error": _finite(error),
    }


def slacks(m: StepMetrics | None, target: float, criteria: Criteria) -> dict[str, float]:
    """Each criterion's normalised slack ``(limit - figure) / limit``: > 0 met, <= 0 failed,
    ``-inf`` where the figure does not exist (None, NaN, infinite)."""
    out = {}
    for name, value in figures(m, target).items():
        limit = getattr(criteria, name)
        out[name] = -math.inf if value is None else (limit - value) / limit
    return out


@dataclass
class Candidate:
    """One evaluated set of gains."""

    gains: tuple[float, float, float]
    how: str  #: "prediction", "bench", or "refused" (the bench would not build these gains)
    reason: str | None  #: why not the prediction (or why refused); None by prediction
    metrics: StepMetrics | None = field(repr=False)
    slacks: dict[str, float]  #: on the nominal timing
    #: each criterion's slack, the worse of the nominal run and the one with
    #: ``robust_latency_s`` more latency (None: that run was not made)
    robust: dict[str, float] | None = None

    @property
    def margin(self) -> float:
        """The smallest nominal slack: > 0 iff every criterion is met."""
        return min(self.slacks.values())

    @property
    def robust_margin(self) -> float:
        """The smallest slack over both timings (the nominal one where there is no other)."""
        return min((self.robust or self.slacks).values())

    @property
    def meets(self) -> bool:
        return self.margin > 0

    @property
    def binding(self) -> str:
        """The criterion nearest to failing (or failing by most), over both timings."""
        judged = self.robust or self.slacks
        return min(CRITERIA, key=lambda k: judged[k])

    @property
    def objective(self) -> float:
        """What the optimiser minimises: minus the smallest graded slack over both timings."""
        return -min(graded(s) for s in (self.robust or self.slacks).values())

    def to_dict(self) -> dict[str, Any]:
        return {
            **dict(zip(GAINS, self.gains, strict=True)),
            "how": self.how,
            "reason": self.reason,
            "figures": None if self.metrics is None else self.metrics.figures(),
            "slack": {k: (v if math.isfinite(v) else None) for k, v in self.slacks.items()},
            "margin": self.margin if math.isfinite(self.margin) else None,
            "robust_slack": None
            if self.robust is None
            else {k: (v if math.isfinite(v) else None) for k, v in self.robust.items()},
            "meets": self.meets,
            "binding": self.binding,
        }


def graded(slack: float) -> float:
    """A slack as the objective counts it: itself where met, ``-log(1 - s)`` where it fails
    (monotonic, with a slope however far it fails), ``FLOOR`` where its figure is missing."""
    if not math.isfinite(slack):
        return FLOOR
    return slack if slack >= 0 else max(FLOOR, -math.log1p(-slack))


def later(scenario: Scenario, latency_s: float) -> Scenario:
    """``scenario`` with ``latency_s`` more wire latency on every frame."""
    now = 0.0 if scenario.wire is None else scenario.wire.latency_s
    return scenario.with_settings([("wire.latency_s", round((now + latency_s) * 1e9) * 1e-9)])


def evaluate_gains(
    job: tuple[Scenario, Criteria, bool, tuple[float, float, float]]
    | tuple[Scenario, Criteria, bool, tuple[float, float, float], float],
) -> Candidate:
    """``(scenario, criteria, bench_only, gains[, robust_latency_s])``: the candidate
    evaluated, by the prediction where it applies (and ``bench_only`` is false), else by a
    bench run whose log is thrown away; with ``robust_latency_s`` > 0 also with that much
    more latency (``Candidate.robust``). A module-level function, so that a process pool
    can run it."""
    scenario, criteria, bench_only, gains = job[:4]
    extra = job[4] if len(job) > 4 else 0.0
    nominal = _evaluate_one(scenario, criteria, bench_only, gains)
    if extra > 0 and nominal.how != "refused":
        other = _evaluate_one(later(scenario, extra), criteria, bench_only, gains)
        nominal.robust = {k: min(v, other.slacks[k]) for k, v in nominal.slacks.items()}
    return nominal


def _evaluate_one(
    scenario: Scenario, criteria: Criteria, bench_only: bool, gains: tuple[float, float, float]
) -> Candidate:
    from .predict import predict_metrics, prediction_applies
    from .scenario import run_scenario

    target = scenario.run.setpoint_m
    try:
        s = with_gains(scenario, gains)
        reason = "bench runs asked for" if bench_only else prediction_applies(s)
        if reason is None:
            m = predict_metrics(s)
            return Candidate(gains, "prediction", None, m, slacks(m, target, criteria))
        with running(), tempfile.TemporaryDirectory(prefix="hilbench-tune-") as tmp:
            m = run_scenario(s, Path(tmp) / "run.log").bench
        return Candidate(gains, "bench", reason, m, slacks(m, target, criteria))
    except BenchError as err:  # gains the ECU refuses (a coefficient its fixed point lacks)
        return Candidate(gains, "refused", str(err), None, slacks(None, target, criteria))


def _rounded(gains: Iterable[float], digits: int = DIGITS) -> tuple[float, float, float]:
    kp, ki, kd = (float(f"{g:.{digits}g}") for g in gains)
    return kp, ki, kd


@dataclass
class TuneResult:
    """What ``tune`` found."""

    scenario: Scenario  #: the base: the scenario as given, its own gains
    config: TuneConfig
    mode: str  #: "prediction" or "bench": which budget, and why
    mode_reason: str | None  #: why bench runs (the prediction's reason on the given gains)
    popsize: int
    maxiter: int
    best: Candidate  #: the winner
    generations: int
    message: str  #: differential evolution's
    polished: bool  #: the polish improved on differential evolution's best
    seeded: bool  #: the given gains were in the first generation
    evaluations: dict[str, int]  #: candidates evaluated, by how
    history: list[dict[str, Any]]  #: per generation: the best so far

    @property
    def meets(self) -> bool:
        return self.best.meets

    def to_dict(self) -> dict[str, Any]:
        c = self.config
        return {
            "objective": "maximise min over the criteria of (limit - figure) / limit, on the "
            "nominal timing and with robust_latency_s more latency; failing slacks graded "
            "-log(1 - s)",
            "robust_latency_s": c.robust_latency_s,
            "mode": self.mode,
            "mode_reason": self.mode_reason,
            "bounds": dict(zip(GAINS, [list(b) for b in c.bounds()], strict=True)),
            "seed": c.seed,
            "popsize": self.popsize,
            "maxiter": self.maxiter,
            "tol": c.tol,
            "polish": c.polish,
            "evaluate": c.evaluate,
            "generations": self.generations,
            "message": self.message,
            "polished": self.polished,
            "seeded_with_given_gains": self.seeded,
            "evaluations": self.evaluations,
            "best": self.best.to_dict(),
            "history": self.history,
        }


class _Population:
    """The map differential evolution evaluates a generation with (its ``workers``): every
    candidate by ``evaluate_gains``, in ``executor`` if given, results in order. DE hands
    over its wrapper of ``one``, which evaluates a single candidate the same way; the map
    evaluates the generation as a whole instead, keeping each candidate's figures and how
    they were found."""

    def __init__(
        self,
        scenario: Scenario,
        criteria: Criteria,
        bench_only: bool,
        executor: Executor | None,
        workers: int,
        robust_latency_s: float = 0.0,
    ) -> None:
        self.scenario, self.criteria, self.bench_only = scenario, criteria, bench_only
        self.robust_latency_s = robust_latency_s
        self.executor, self.workers = executor, max(1, workers)
        self.seen: list[Candidate] = []

    def evaluate(self, points: Iterable[Sequence[float]]) -> list[Candidate]:
        jobs = [
            (self.scenario, self.criteria, self.bench_only, _rounded(x), self.robust_latency_s)
            for x in points
        ]
        if self.executor is None:
            out = [evaluate_gains(j) for j in jobs]
        else:
            chunk = max(1, len(jobs) // (4 * self.workers))
            out = list(self.executor.map(evaluate_gains, jobs, chunksize=chunk))
        self.seen += out
        return out

    def __call__(self, func: Callable[[Any], float], points: Iterable[Any]) -> list[float]:
        return [c.objective for c in self.evaluate(points)]

    def one(self, x: Sequence[float]) -> float:
        """One candidate, here: the polish's evaluations."""
        return self.evaluate([x])[0].objective

    def best(self) -> Candidate:
        """The best seen; the first of equals (deterministic)."""
        return min(self.seen, key=lambda c: c.objective)


def tune(
    base: Scenario,
    config: TuneConfig | None = None,
    *,
    executor: Executor | None = None,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
) -> TuneResult:
    """Search the gains that meet ``config.criteria`` on ``base`` with the largest margin
    (see the module docstring). ``executor``: where candidates are evaluated (a process
    pool of ``workers``; default here, one at a time). ``progress``: called with a line
    per generation."""
    import numpy as np
    from scipy.optimize import differential_evolution, minimize

    from .predict import prediction_applies

    config = config or TuneConfig(criteria=PAPER_CRITERIA)
    bench_only = config.evaluate == "bench"
    mode_reason = "bench runs asked for" if bench_only else prediction_applies(base)
    mode = "prediction" if mode_reason is None else "bench"
    popsize = config.popsize or BUDGETS[mode][0]
    maxiter = config.maxiter or BUDGETS[mode][1]
    bounds = config.bounds()
    given = tuple(getattr(base.ecu, g) for g in GAINS)
    seeded = all(lo <= g <= hi for g, (lo, hi) in zip(given, bounds, strict=True))
    population = _Population(
        base, config.criteria, bench_only, executor, workers, config.robust_latency_s
    )
    history: list[dict[str, Any]] = []

    def generation(intermediate_result: Any) -> None:
        best = population.best()
        history.append(
            {
                "generation": len(history) + 1,
                "evaluated": len(population.seen),
                **dict(zip(GAINS, best.gains, strict=True)),
                "margin": best.margin if math.isfinite(best.margin) else None,
            }
        )
        if progress is not None:
            kp, ki, kd = best.gains
            progress(
                f"generation {len(history)}/{maxiter}: best PID {kp:.4g}/{ki:.4g}/{kd:.4g}, "
                f"margin {best.margin:.4f}; {len(population.seen)} evaluated"
            )

    result = differential_evolution(
        population.one,
        bounds,
        popsize=popsize,
        maxiter=maxiter,
        tol=config.tol,
        rng=np.random.default_rng(config.seed),
        polish=False,
        updating="deferred",
        workers=population,
        x0=list(given) if seeded else None,
        callback=generation,
    )
    de_best = population.best()
    polished = False
    if config.polish:
        if progress is not None:
            progress(f"polishing from PID {'/'.join(f'{g:.4g}' for g in de_best.gains)}")
        minimize(
            population.one,
            np.array(de_best.gains),
            method="Nelder-Mead",
            bounds=bounds,
            options={"maxfev": POLISH_EVALS[mode], "xatol": 1e-3, "fatol": 1e-4},
        )
        polished = population.best().objective < de_best.objective
    best = population.best()
    counts = {how: 0 for how in ("prediction", "bench", "refused")}
    for c in population.seen:
        counts[c.how] += 1
    return TuneResult(
        scenario=base,
        config=config,
        mode=mode,
        mode_reason=mode_reason,
        popsize=popsize,
        maxiter=maxiter,
        best=best,
        generations=int(result.nit),
        message=str(result.message),
        polished=polished,
        seeded=seeded,
        evaluations=counts,
        history=history,
    )
