"""The step metrics and the paper's verdict from a CAN log alone (``hilbench metrics LOG``).

Any log ``hilbench.logs.read_log`` reads (the bench's own, a ``candump -L`` capture, python-can's
``.asc``, ``.blf``, ``.csv``, ``.trc``) is decoded with the DBC; the step is the first
``LevelSetpoint`` frame whose ``Setpoint`` differs from the one before (``--step-at`` sets the
time instead), and the level is measured from it with ``hilbench.metrics.step_metrics``, the
same function and the same series (``last_per_instant``) the bench's run uses for its
bus-level figures. So on a run's own log it gives the run JSON's ``bus`` figures: exactly
when frames arrive the instant they are sent; with a wire model the log only knows when the
step frame *arrived*, the JSON measures from when the tester *sent* it (``step_time_s``), and
``--step-at STEP_TIME_S`` gives the JSON's figures (see README, "Metrics from any log").
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from itertools import pairwise
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .dbc import qualified_signal
from .errors import LogError
from .metrics import PAPER_CRITERIA, StepMetrics, last_per_instant, step_metrics

if TYPE_CHECKING:
    from cantools.database.can import Database, Message

    from .logs import DecodedLog

# numpy is imported by the functions that compute: ``LEVEL`` is a default of ``hilbench
# metrics``, whose ``--help`` imports no numerics.

__all__ = [
    "LEVEL",
    "SETPOINT",
    "IdStats",
    "LogMetrics",
    "SetpointStep",
    "id_stats",
    "log_metrics",
    "signal_of",
]

#: The message and signal the step is found on (the tester's, in the bench's contract).
SETPOINT = ("LevelSetpoint", "Setpoint")
#: The default measured signal: the level as the plant sends it.
LEVEL = "TankLevel.Level"


@dataclass(frozen=True)
class SetpointStep:
    """Where the step is measured from and the setpoint on either side of it."""

    time_s: float  #: on the log's own time base
    before: float | None  #: the setpoint in force before the step (None: no frame before it)
    after: float | None  #: the target: the setpoint after it (None: no setpoint in the log)
    source: str  #: "setpoint" (found on the bus) or "--step-at" (given)


@dataclass(frozen=True)
class IdStats:
    """Traffic of one id: how many frames, how often."""

    id: str  #: as candump prints it
    name: str | None  #: the DBC message, None if the DBC does not know the id
    frames: int
    rate_hz: float | None  #: (frames - 1) over the time from the first to the last
    median_interval_s: float | None


@dataclass(frozen=True)
class LogMetrics:
    """Everything ``hilbench metrics`` reports about one log."""

    path: Path
    frames: int
    signal: str  #: MESSAGE.SIGNAL measured
    unit: str
    step: SetpointStep
    #: None when the log's time stamps are no time axis (``refused`` says why)
    metrics: StepMetrics | None
    criteria: dict[str, bool] | None  #: the paper's, None without a target or figures
    ids: list[IdStats]
    #: message -> frames, counter gaps (ok_some_lost), repeats, CRC errors, all statuses
    e2e: dict[str, dict[str, Any]]
    problems: list[str]
    #: why the figures were not computed: the log's time goes backwards or is not finite
    refused: str | None = None

    @property
    def meets_criteria(self) -> bool | None:
        return None if self.criteria is None else all(self.criteria.values())

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (NaN as None)."""
        return {
            "log": str(self.path),
            "frames": self.frames,
            "signal": self.signal,
            "unit": self.unit,
            "step": asdict(self.step),
            "metrics": None if self.metrics is None else self.metrics.figures(),
            "all_metrics": None if self.metrics is None else self.metrics.to_dict(),
            "refused": self.refused,
            "meets_criteria": self.meets_criteria,
            "criteria": self.criteria,
            "ids": [asdict(i) for i in self.ids],
            "e2e": self.e2e,
            "problems": self.problems,
        }


def signal_of(db: Database, spec: str, option: str = "--signal") -> tuple[Message, str]:
    """The DBC message and signal name ``MESSAGE.SIGNAL`` names; ``ConfigError`` naming
    ``option`` if it names none."""
    message, signal = qualified_signal(db, spec, option)
    return message, signal.name


def find_step(log: DecodedLog, step_at: float | None = None) -> SetpointStep:
    """The first change of ``LevelSetpoint.Setpoint`` (or the setpoint around ``step_at``);
    ``LogError`` naming the log if there is none and no ``step_at``."""
    message, signal = SETPOINT
    frames = list(zip(*(a.tolist() for a in log.series(message, signal)), strict=True))
    if step_at is not None:
        before = [v for t, v in frames if t < step_at]
        return SetpointStep(
            step_at, before[-1] if before else None, frames[-1][1] if frames else None, "--step-at"
        )
    for (_, v0), (t1, v1) in pairwise(frames):
        if v1 != v0:
            return SetpointStep(t1, v0, v1, "setpoint")
    if not frames:
        raise LogError(
            f"{log.path}: no {message} frames, so no step on the setpoint to "
            "measure from (give --step-at T)"
        )
    raise LogError(
        f"{log.path}: no step on the setpoint: {message}.{signal} is {frames[0][1]:g} "
        f"in all {len(frames)} frames (give --step-at T)"
    )


def id_stats(log: DecodedLog) -> list[IdStats]:
    """Frames, rate and median interval of every id in the log, by id."""
    import numpy as np

    out = []
    for key in sorted(log.ids):
        track = log.ids[key]
        t = np.sort(np.frombuffer(track.t, dtype=np.float64))
        t = t[np.isfinite(t)]
        span = float(t[-1] - t[0]) if t.size > 1 else 0.0
        rate = (t.size - 1) / span if span > 0 else None
        median = float(np.median(np.diff(t))) if t.size > 1 else None
        out.append(IdStats(track.id_text, track.name, len(track.t), rate, median))
    return out


def e2e_summary(log: DecodedLog) -> dict[str, dict[str, Any]]:
    """Per protected message: frames, counter gaps, repeats and CRC errors (E2E statuses)."""
    return {
        name: {
            "frames": sum(c.values()),
            "counter_gaps": c["ok_some_lost"],
            "repeats": c["repeated"],
            "crc_errors": c["wrong_crc"],
            "statuses": dict(sorted(c.items())),
        }
        for name, c in sorted(log.e2e.items())
    }


def _no_signal(log: DecodedLog, message: Message, dbc_name: str) -> LogError:
    not_decoded = {
        problem: n for (_, name, problem), n in log.undecodable.items() if name == message.name
    }
    if not_decoded:
        why = ", ".join(f"{n} {p}" for p, n in sorted(not_decoded.items()))
        return LogError(f"{log.path}: no {message.name} frame decodes ({why})")
    unknown = {(i, p): n for (i, name, p), n in log.undecodable.items() if name is None}
    tail = ""
    if unknown:
        tail = (
            f" {sum(unknown.values())} frames of {len({i for i, _ in unknown})} ids the "
            "DBC does not know"
        )
    return LogError(
        f"{log.path}: no {message.name} frames: is it a log of this bench's DBC ({dbc_name})?{tail}"
    )


def log_metrics(
    log: DecodedLog,
    db: Database,
    signal: str = LEVEL,
    step_at: float | None = None,
    dbc_name: str = "pump.dbc",
) -> LogMetrics:
    """The report on ``log`` (decoded with ``db``): see the module's docstring. Read it
    with ``signals=[(message, signal), SETPOINT]`` to keep what is measured (else both are
    read again). A log whose time goes backwards, or has a stamp that is not finite, gets
    no figures (``refused``): a step response is a function of time, and across such a
    stamp the samples' order and spacing are not the bus's."""
    import numpy as np

    message, name = signal_of(db, signal)
    t, y = log.series(message.name, name)
    if t.size == 0:
        raise _no_signal(log, message, dbc_name)
    step = find_step(log, step_at)
    refused = log.clock_fault()
    m = criteria = None
    if refused is None:
        t, y = last_per_instant(t, y)  # (in time order: nothing went backwards)
        after = int(np.count_nonzero(t >= step.time_s))
        if after < 2:
            raise LogError(
                f"{log.path}: {after} {signal} sample(s) at or after the step at "
                f"{step.time_s:.6f} s: a step response needs two or more"
            )
        m = step_metrics(t, y, t_step=step.time_s)
        criteria = None if step.after is None else PAPER_CRITERIA.check(m, step.after)
    unit = message.get_signal_by_name(name).unit or ""
    return LogMetrics(
        log.path,
        log.frame_count,
        signal,
        unit,
        step,
        m,
        criteria,
        id_stats(log),
        e2e_summary(log),
        log.problems(),
        None if refused is None else f"no figures: {refused}",
    )
