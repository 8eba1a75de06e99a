"""The results model: what a command writes as JSON, and reads back.

Every JSON file a command writes has one shape::

    {"settings": {...the whole effective scenario (Scenario.to_dict)...},
     "mode": {...how it ran: real time, the bus...},
     "runs": [{...one RunRecord.to_dict() per run...}],
     ...the command's own tables (a paper's criteria, a margin's searches)...}

``settings`` is the resolved scenario, so ``hilbench run --scenario run.json`` (or
``load_scenario`` on it) reruns the run: the same log, byte for byte, in virtual time.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

from .errors import ConfigError
from .metrics import PAPER_CRITERIA, StepMetrics
from .outputs import write_atomic
from .scenario import RunResult
from .settings import Scenario

__all__ = ["RunRecord", "write_json"]


@dataclass
class RunRecord:
    """One run as its JSON row: figures, verdicts, counters, where the log is. Optional parts
    (a prediction, the wire, faults, real-time timing, the paper's and the reference's
    figures) are left out of the JSON when absent."""

    name: str
    open_loop: bool
    kp: float | None
    ki: float | None
    kd: float | None
    bench: dict[str, Any]
    bus: dict[str, Any]
    meets_criteria: dict[str, bool]
    criteria_detail: dict[str, dict[str, bool]]
    steady_state_error: dict[str, float | None]
    peak: dict[str, float | None]
    step_time_s: float
    frames: dict[str, int]
    ecu: dict[str, Any]
    plant: dict[str, Any]
    log: str
    #: the log's ``format`` (its suffix), ``time_base`` (``virtual``: t from 0;
    #: ``wall-clock``: epoch seconds) and ``start_unix_s`` (the run's time 0 on the wall
    #: clock, or None); ``path`` is ``log``
    log_info: dict[str, Any] | None = None
    prediction: dict[str, Any] | None = None
    prediction_reason: str | None = None
    paper: dict[str, Any] | None = None
    reference: dict[str, Any] | None = None
    timing: dict[str, Any] | None = None
    wire: dict[str, Any] | None = None
    faults: dict[str, Any] | None = None
    #: Figures that do not exist (``None`` above), and why: per source (``bench``, ``bus``,
    #: ``prediction``, ``reference``) figure -> reason, and ``criteria``: criterion ->
    #: reason for a verdict that failed for want of its figure.
    undefined: dict[str, dict[str, str]] | None = None
    #: Parts left out of the JSON when absent.
    OPTIONAL: ClassVar[tuple[str, ...]] = (
        "log_info",
        "paper",
        "reference",
        "timing",
        "wire",
        "faults",
        "undefined",
    )

    @classmethod
    def from_result(
        cls,
        result: RunResult,
        json_dir: Path,
        *,
        attached: bool = False,
        realtime: bool = False,
        prediction: StepMetrics | None = None,
        prediction_reason: str | None = None,
        paper: dict[str, Any] | None = None,
        reference: StepMetrics | None = None,
    ) -> RunRecord:
        """The record of ``result``; its log path relative to ``json_dir``."""
        s = result.scenario
        target = s.run.setpoint_m
        verdicts = {"bench": result.meets_criteria}
        detail = {"bench": PAPER_CRITERIA.check(result.bench, target)}
        sse: dict[str, float | None] = {"bench": result.bench.steady_state_error(target)}
        peak: dict[str, float | None] = {"bench": result.bench.peak}
        if reference is not None:
            verdicts["reference"] = PAPER_CRITERIA.met(reference, target)
            sse["reference"] = reference.steady_state_error(target)
            peak["reference"] = reference.peak
        undefined = {
            name: m.reasons()
            for name, m in (
                ("bench", result.bench),
                ("bus", result.bus),
                ("prediction", prediction),
                ("reference", reference),
            )
            if m is not None and m.reasons()
        }
        criteria = PAPER_CRITERIA.reasons(result.bench, target)
        if criteria:
            undefined["criteria"] = criteria
        gains = (
            (None, None, None) if attached or s.run.open_loop else (s.ecu.kp, s.ecu.ki, s.ecu.kd)
        )
        log = os.path.relpath(result.log.resolve(), json_dir.resolve())
        return cls(
            name=s.label,
            open_loop=s.run.open_loop,
            kp=gains[0],
            ki=gains[1],
            kd=gains[2],
            bench=result.bench.figures(),
            bus=result.bus.figures(),
            meets_criteria=verdicts,
            criteria_detail=detail,
            steady_state_error=sse,
            peak=peak,
            step_time_s=result.step_time_s,
            frames=result.frames,
            ecu=result.ecu,
            plant=result.plant,
            log=log,
            log_info={"path": log, **result.log_info()},
            prediction=None if prediction is None else prediction.figures(),
            prediction_reason=prediction_reason,
            paper=paper,
            reference=None if reference is None else reference.figures(),
            timing=result.timing if realtime else None,
            wire=result.wire,
            faults=result.faults,
            undefined=undefined or None,
        )

    def to_dict(self) -> dict[str, Any]:
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        for key in self.OPTIONAL:
            if out[key] is None:
                del out[key]
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunRecord:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(data) - names
        if unknown:
            raise ConfigError(f"a run record has unknown keys: {', '.join(sorted(unknown))}")
        return cls(**data)


def write_json(
    path: Path,
    scenario: Scenario,
    runs: list[RunRecord],
    *,
    mode: dict[str, Any] | None = None,
    option: str = "--json",
    **tables: Any,
) -> None:
    """The command's JSON file, written whole or not at all (a temporary file beside it,
    then renamed): ``settings`` (the resolved scenario), ``mode``, ``runs`` and ``tables``.
    ``OutputError`` naming the file if it cannot be written (``hilbench.outputs``)."""
    data: dict[str, Any] = {"settings": scenario.resolved().to_dict()}
    if mode is not None:
        data["mode"] = mode
    data["runs"] = [r.to_dict() for r in runs]
    data.update(tables)
    write_atomic(path, json.dumps(data, indent=2) + "\n")
