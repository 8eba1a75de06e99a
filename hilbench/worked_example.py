"""The worked example: the paper's PID 12/15/3 behind a CAN bus, six ways, from one scenario.

One definition, shared by ``tools/worked_example.py`` (the README's table and
``docs/worked_example.png``, from the ``hilbench paper`` defaults) and ``hilbench report``
(the same, from the paper run's own scenario). Each case is the base scenario's PID 12/15/3
(``hilbench.paper.paper_scenarios``) with a few settings on top, run on the bench in
virtual time (``run_scenario``), beside the analytic prediction where the loop is linear
(``hilbench.predict``), or the reason why not; the first row is the continuous-time
reference (``hilbench.reference``, the paper's own model), no bus at all:

1. continuous (the paper's model);
2. the base scenario's own timing (at the paper preset: sensors and ECU every 1 ms);
3. ``--ecu-period 0.01``;
4. ``--ecu-period 0.01 --latency 0.02``;
5. ``--ecu-period 0.01 --dbc dbc/variants/level_12bit.dbc`` (a 12-bit level sensor);
6. ``--ecu-period 0.01 --supply 0,24`` (a 0-24 V pump supply).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import pump_dbc

from .metrics import PAPER_CRITERIA, Criteria, StepMetrics, step_metrics
from .paper import paper_scenarios
from .predict import predict, prediction_applies
from .reference import reference_response
from .scenario import Scenario, run_scenario

__all__ = ["CASES", "CONTINUOUS", "CONTROLLER", "WorkedRow", "worked_example", "worked_example_png"]

CONTROLLER = "PID 12/15/3"
#: The first row's label: the paper's continuous-time loop, the reference.
CONTINUOUS = "continuous (the paper's model)"
_VARIANT = Path(pump_dbc.DBC_PATH).parent / "variants" / "level_12bit.dbc"

#: (label, the ``hilbench paper`` options, the same as settings on top of the base).
CASES: tuple[tuple[str, str, tuple[tuple[str, Any], ...]], ...] = (
    ("base timing", "", ()),
    ("10 ms", "--ecu-period 0.01", (("ecu.period_s", 0.01),)),
    (
        "10 ms + 20 ms latency",
        "--ecu-period 0.01 --latency 0.02",
        (("ecu.period_s", 0.01), ("wire.latency_s", 0.02)),
    ),
    (
        "10 ms, 12-bit level",
        "--ecu-period 0.01 --dbc dbc/variants/level_12bit.dbc",
        (("ecu.period_s", 0.01), ("dbc.file", str(_VARIANT))),
    ),
    (
        "10 ms, 0-24 V supply",
        "--ecu-period 0.01 --supply 0,24",
        (("ecu.period_s", 0.01), ("actuator.supply_v", (0.0, 24.0))),
    ),
)


@dataclass
class WorkedRow:
    """One way of running PID 12/15/3: its figures and its curve (t after the step, s)."""

    label: str
    options: str | None  #: the ``hilbench paper`` options (None: the continuous reference)
    metrics: StepMetrics  #: the bench's (the reference's for the continuous row)
    prediction: StepMetrics | None  #: the analytic prediction's, where it applies
    why_not: str | None  #: why there is no prediction (None: there is one)
    failed: list[str]  #: the criteria the figures miss
    t: np.ndarray
    level_m: np.ndarray
    predicted_m: np.ndarray | None


def _controller(base: Scenario) -> Scenario:
    (pid,) = [s for s in paper_scenarios(base) if s.name == CONTROLLER]
    return pid


def worked_example(base: Scenario, criteria: Criteria = PAPER_CRITERIA) -> list[WorkedRow]:
    """The rows of the worked example, from ``base`` (a ``hilbench paper`` scenario)."""
    pid = _controller(base)
    target = pid.run.setpoint_m
    rows = []
    with tempfile.TemporaryDirectory(prefix="hilbench-worked-") as tmp:
        for label, options, settings in CASES:
            s = pid.with_settings(list(settings)) if settings else pid
            r = run_scenario(s, Path(tmp) / "run.log")
            why = prediction_applies(s)
            p = None
            predicted = None
            if why is None:
                p = predict(s)
                predicted = p.level_m[: r.t.size]
            checks = criteria.check(r.bench, target)
            rows.append(
                WorkedRow(
                    label,
                    options,
                    r.bench,
                    None if p is None else p.metrics,
                    why,
                    [k for k, ok in checks.items() if not ok],
                    r.t,
                    r.level_m,
                    predicted,
                )
            )
    t = rows[0].t
    ecu = pid.ecu
    ref = reference_response(ecu.kp, ecu.ki, ecu.kd, t) * target
    m = step_metrics(t, ref, t_step=0.0)
    checks = criteria.check(m, target)
    rows.insert(
        0,
        WorkedRow(
            CONTINUOUS,
            None,
            m,
            None,
            "the reference itself",
            [k for k, ok in checks.items() if not ok],
            t,
            ref,
            None,
        ),
    )
    return rows


def worked_example_png(
    rows: list[WorkedRow], *, setpoint_m: float = 1.0, t_max_s: float = 3.0
) -> bytes:
    """The plot of ``docs/worked_example.png``: each bench row coloured, its prediction
    black dashed on top (the continuous row is the reference itself, drawn thin)."""
    from .plot import step_responses_png

    curves = [(r.label, r.t, r.level_m, r.predicted_m) for r in rows if r.options is not None]
    return step_responses_png(
        curves,
        title=f"{CONTROLLER} behind a CAN bus (hilbench, virtual time)",
        legend_title="coloured: bench, black dashed: analytic prediction",
        setpoint_m=setpoint_m,
        t_max_s=t_max_s,
        criteria=PAPER_CRITERIA,
    )
