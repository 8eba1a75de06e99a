"""``hilbench report``: a ``hilbench paper`` run as one HTML page (and Markdown, JUnit XML).

``load_report`` reads the paper run's JSON (and, optionally, a sweep's, a margin's and a
tune's), checks each is the JSON of the command it is given as, and reads the level of each
run from its log (the bus's series, from the step on). ``html``, ``markdown`` and ``junit``
render it: Table I beside the continuous reference and the bench, each cell against the
paper's design criteria; Figs. 4-9 as the paper has them, the bench's response with the
reference dashed on top, the settling band and the overshoot limit drawn; timing tables from
the margin and tune JSON; the run's settings; the versions and the machine.
"""

from __future__ import annotations

import base64
import datetime
import html as _html
import json
import math
import os
import platform
import sys
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np

from .dbc import load_dbc
from .errors import ConfigError, LogError
from .logmetrics import LEVEL
from .logs import read_log
from .margin import PARAMETERS
from .metrics import FIGURES, Criteria, StepMetrics, last_per_instant
from .results import RunRecord

__all__ = [
    "FIGS",
    "Report",
    "fault_cell_text",
    "fault_matrix_rows",
    "html",
    "junit",
    "load_report",
    "markdown",
    "table_rows",
]

#: The paper's figures: (number, caption, the runs it plots).
FIGS: tuple[tuple[int, str, tuple[str, ...]], ...] = (
    (4, "Step response with and without proportional controller", ("Open loop", "P 10")),
    (5, "Step response with proportional-integral (PI) controller", ("PI 10/10",)),
    (6, "Step response with proportional-derivative (PD) controller", ("PD 10/5",)),
    (7, "Step response with PID controller (Kp=12, Ki=15, Kd=3)", ("PID 12/15/3",)),
    (8, "Step response with PID controller (Kp=9, Ki=15, Kd=2)", ("PID 9/15/2",)),
    (
        9,
        "All the controllers in one plot",
        ("Open loop", "P 10", "PI 10/10", "PD 10/5", "PID 12/15/3", "PID 9/15/2"),
    ),
)

#: A figure's name as a reader says it, and its unit.
LABELS = {
    "rise_time_s": ("rise time", "s"),
    "settling_time_s": ("settling time", "s"),
    "overshoot_pct": ("overshoot", "%"),
    "steady_state": ("steady state", "m"),
    "steady_state_error": ("steady-state error", ""),
}
#: The criterion a figure is judged by (rise time has none).
CRITERION = {
    "settling_time_s": "settling_time_s",
    "overshoot_pct": "overshoot_pct",
    "steady_state": "steady_state_error",
}
SOURCES = ("paper", "reference", "bench")
VERSIONS = ("python-can", "cantools", "numpy", "scipy", "matplotlib", "hilbench")


@dataclass
class Report:
    """What a report shows: the paper JSON (``data``), where it is, the criteria it was
    judged by, each run's level from its log, and the optional JSONs."""

    json_path: Path
    data: dict[str, Any]
    criteria: Criteria
    setpoint_m: float
    curves: dict[str, tuple[np.ndarray, np.ndarray]]  #: run -> (t after the step, level)
    extra: dict[str, tuple[Path, dict[str, Any]]] = field(default_factory=dict)
    made: str = ""  #: when the report was made (UTC, ISO 8601)

    @property
    def runs(self) -> list[dict[str, Any]]:
        return list(self.data["runs"])

    def log_of(self, run: dict[str, Any]) -> Path:
        return self.json_path.parent / run["log"]


# -- reading ---------------------------------------------------------------------------------


def _read_json(path: Path, option: str) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{option} {path}: no such file") from None
    except IsADirectoryError:
        raise ConfigError(f"{option} {path}: is a folder; give the command's JSON file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{option} {path}: cannot read it: {err}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"{option} {path}: not JSON: {err}") from None
    if not isinstance(data, dict) or not isinstance(data.get("settings"), dict):
        raise ConfigError(f"{option} {path}: not the JSON of a hilbench command (no settings)")
    return data


def command_of(data: dict[str, Any]) -> str:
    """Which ``hilbench`` command wrote ``data`` (by the tables only it writes)."""
    if "fault_matrix" in data:
        return "fault-matrix"
    if "sweep" in data:
        return "sweep"
    if "tune" in data:
        return "tune"
    if "margins" in data:
        return "margin"
    runs = data.get("runs")
    if isinstance(runs, list) and runs and all(isinstance(r, dict) and "paper" in r for r in runs):
        return "paper"
    return "run"


def _expect(path: Path, data: dict[str, Any], option: str, command: str) -> None:
    found = command_of(data)
    if found != command:
        raise ConfigError(
            f"{option} {path}: is the JSON of hilbench {found}, not of hilbench {command}"
        )


def _criteria(path: Path, data: dict[str, Any]) -> Criteria:
    table = data.get("criteria")
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: criteria: expected a table, got {table!r}")
    try:
        return Criteria(**table)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"{path}: criteria: {err}") from None


def _setting(path: Path, data: dict[str, Any], section: str, key: str, default: Any) -> Any:
    table = data["settings"].get(section, {})
    if not isinstance(table, dict):
        raise ConfigError(f"{path}: settings.{section}: not a table")
    return table.get(key, default)


def load_report(
    source: Path,
    *,
    sweep: Path | None = None,
    margin: Path | None = None,
    tune: Path | None = None,
    fault_matrix: Path | None = None,
    made: str | None = None,
) -> Report:
    """The report of the paper run ``source`` (its output folder, or its JSON file).
    ``ConfigError`` (one line) for a folder without ``paper.json``, a JSON of another
    command, or a run without its log."""
    if source.is_dir():
        json_path = source / "paper.json"
        if not json_path.is_file():
            raise ConfigError(
                f"{source}: no paper.json in this folder: give the --out folder of a "
                "hilbench paper run (or its JSON)"
            )
    elif source.exists():
        json_path = source
    else:
        raise ConfigError(f"{source}: no such folder or file")
    data = _read_json(json_path, "RUN")
    _expect(json_path, data, "RUN", "paper")
    criteria = _criteria(json_path, data)
    for i, run in enumerate(data["runs"]):
        try:
            RunRecord.from_dict(run)
        except (TypeError, ConfigError) as err:
            raise ConfigError(f"{json_path}: runs[{i}]: not a run record: {err}") from None
    setpoint = _setting(json_path, data, "run", "setpoint_m", 1.0)
    extra = {}
    for option, path, command in (
        ("--sweep", sweep, "sweep"),
        ("--margin", margin, "margin"),
        ("--tune", tune, "tune"),
        ("--fault-matrix", fault_matrix, "fault-matrix"),
    ):
        if path is not None:
            other = _read_json(path, option)
            _expect(path, other, option, command)
            if command == "fault-matrix":
                _check_fault_matrix(path, other["fault_matrix"])
            extra[command] = (path, other)
    report = Report(json_path, data, criteria, float(setpoint), {}, extra)
    report.made = made or datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    db = load_dbc(_setting(json_path, data, "dbc", "file", None))
    message, signal = LEVEL.split(".")
    for run in report.runs:
        log = report.log_of(run)
        if not log.is_file():
            raise LogError(f"{log}: no such log (the log of {run['name']} in {json_path})")
        t, y = read_log(log, db, signals=[(message, signal)]).series(message, signal)
        t, y = last_per_instant(t, y)
        after = t >= run["step_time_s"]
        report.curves[run["name"]] = (t[after] - run["step_time_s"], y[after])
    return report


# -- the fault matrix ------------------------------------------------------------------------

#: What a fault-matrix cell must hold, and of which type (``hilbench.fault_matrix.Cell.to_dict``).
_CELL_KEYS: dict[str, type | tuple[type, ...]] = {
    "controller": str,
    "fault": str,
    "verdict": str,
    "did": str,
    "deadline_s": (int, float, type(None)),
    "reaction_s": (int, float, type(None)),
    "recovery_deadline_s": (int, float, type(None)),
    "recovery_s": (int, float, type(None)),
}
VERDICTS = ("pass", "fail", "not reachable")


def _check_fault_matrix(path: Path, table: Any) -> None:
    """``ConfigError`` (one line, naming the file and the field) unless ``table`` is the
    ``fault_matrix`` of ``hilbench fault-matrix --json``."""
    where = f"--fault-matrix {path}: fault_matrix"
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
    controllers = table.get("controllers")
    if not isinstance(controllers, list) or not all(isinstance(c, str) for c in controllers):
        raise ConfigError(f"{where}.controllers: expected a list of names")
    faults = table.get("faults")
    if not isinstance(faults, list) or not all(
        isinstance(f, dict) and isinstance(f.get("fault"), str) for f in faults
    ):
        raise ConfigError(f"{where}.faults: expected a list of tables with a 'fault' name")
    keys = [f["fault"] for f in faults]
    cells = table.get("cells")
    if not isinstance(cells, list):
        raise ConfigError(f"{where}.cells: expected a list of cells")
    for i, cell in enumerate(cells):
        if not isinstance(cell, dict):
            raise ConfigError(f"{where}.cells[{i}]: expected a table")
        for key, kind in _CELL_KEYS.items():
            if key not in cell:
                raise ConfigError(f"{where}.cells[{i}]: no '{key}'")
            if not isinstance(cell[key], kind) or isinstance(cell[key], bool):
                raise ConfigError(f"{where}.cells[{i}].{key}: wrong type ({cell[key]!r})")
        if cell["verdict"] not in VERDICTS:
            raise ConfigError(
                f"{where}.cells[{i}].verdict: expected one of {', '.join(VERDICTS)}, "
                f"got {cell['verdict']!r}"
            )
        if cell["controller"] not in controllers:
            raise ConfigError(
                f"{where}.cells[{i}].controller: {cell['controller']!r} is not in controllers"
            )
        if cell["fault"] not in keys:
            raise ConfigError(f"{where}.cells[{i}].fault: {cell['fault']!r} is not in faults")


def _ms(value: float | None) -> str:
    return "never" if value is None else f"{value * 1e3:.0f} ms"


def fault_cell_text(cell: dict[str, Any]) -> str:
    """A fault-matrix cell, short: the verdict, the reaction (and recovery) against its
    deadline."""
    parts = [cell["verdict"]]
    if cell["verdict"] != "not reachable" and cell["deadline_s"] is not None:
        parts.append(f"{_ms(cell['reaction_s'])} (deadline {_ms(cell['deadline_s'])})")
    if cell["recovery_deadline_s"] is not None:
        back, deadline = _ms(cell["recovery_s"]), _ms(cell["recovery_deadline_s"])
        parts.append(f"back {back} (deadline {deadline})")
    return ": ".join(parts[:2]) + "".join(f"; {p}" for p in parts[2:])


def fault_matrix_rows(report: Report) -> tuple[list[str], list[tuple[str, list[dict | None]]]]:
    """The fault matrix's faults (the columns) and, per controller (a row), its cells in
    the columns' order (``None``: not run)."""
    _, data = report.extra["fault-matrix"]
    table = data["fault_matrix"]
    keys = [f["fault"] for f in table["faults"]]
    cells = {(c["controller"], c["fault"]): c for c in table["cells"]}
    rows = [(name, [cells.get((name, k)) for k in keys]) for name in table["controllers"]]
    return keys, rows


_FAULT_CLASS = {"pass": "meets", "fail": "fails", "not reachable": "none"}


# -- Table I ---------------------------------------------------------------------------------


def _metrics(figures: dict[str, Any] | None, initial: float = 0.0) -> StepMetrics:
    given = figures or {}
    f = [math.nan if given.get(k) is None else float(given[k]) for k in FIGURES]
    rise, settling, overshoot, steady = f
    return StepMetrics(
        rise_time_s=rise,
        settling_time_s=settling,
        overshoot_pct=overshoot,
        steady_state=steady,
        peak=math.nan,
        peak_time_s=math.nan,
        initial=initial,
    )


def _fmt(value: float | None, unit: str = "") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "none"
    return f"{value:.4g}{' ' + unit if unit else ''}"


def table_rows(report: Report) -> list[dict[str, Any]]:
    """Table I, one row per run and figure: each source's value (``None``: it does not
    exist, ``why`` says why), whether it meets its criterion (``None``: no criterion), and
    the bench's deviation from the paper and from the reference."""
    rows = []
    target = report.setpoint_m
    for run in report.runs:
        undefined = run.get("undefined") or {}
        checks = {
            "paper": report.criteria.check(_metrics(run.get("paper")), target),
            "reference": report.criteria.check(_metrics(run.get("reference")), target),
            "bench": run["criteria_detail"]["bench"],
        }
        for fig in FIGURES:
            cells = {}
            for src in SOURCES:
                value = (run.get(src) or {}).get(fig)
                why = undefined.get(src, {}).get(fig)
                if value is None and why is None and src == "paper":
                    why = "not in Table I" if run.get("open_loop") else "not printed"
                crit = CRITERION.get(fig)
                # The paper's and the reference's missing figures are not judged; the
                # bench's are: a figure that does not exist fails its criterion.
                judged = crit is not None and (value is not None or src == "bench")
                cells[src] = {
                    "value": value,
                    "why": why,
                    "meets": checks[src][crit] if judged else None,
                }
            bench = cells["bench"]["value"]
            dev: dict[str, tuple[float, float | None] | None] = {}
            for src in ("paper", "reference"):
                other = cells[src]["value"]
                if bench is None or other is None:
                    dev[src] = None
                else:
                    dev[src] = (bench - other, (bench - other) / other * 100 if other else None)
            rows.append({"run": run["name"], "figure": fig, "cells": cells, "deviation": dev})
    return rows


def _cell_text(cell: dict[str, Any], fig: str) -> str:
    if cell["value"] is None:
        return f"none ({cell['why']})" if cell["why"] else "none"
    return _fmt(cell["value"], LABELS[fig][1])


def _dev_text(dev: tuple[float, float | None] | None, fig: str) -> str:
    if dev is None:
        return "-"
    diff, pct = dev
    unit = LABELS[fig][1]
    unit = " pt" if unit == "%" else f" {unit}"
    rel = "" if pct is None else f" ({pct:+.2g} %)"
    return f"{diff:+.3g}{unit}{rel}"


def _verdict(meets: bool | None) -> str:
    return "" if meets is None else ("meets" if meets else "fails")


# -- figures ---------------------------------------------------------------------------------


def figure_pngs(report: Report) -> list[tuple[int, str, bytes]]:
    """Figs. 4-9 as PNG bytes: (number, caption, PNG)."""
    from .plot import step_responses_png
    from .reference import reference_response

    runs = {r["name"]: r for r in report.runs}
    duration = _setting(report.json_path, report.data, "run", "duration_s", None)
    out = []
    for number, caption, names in FIGS:
        curves = []
        for name in names:
            if name not in runs:
                continue
            r = runs[name]
            t, y = report.curves[name]
            kp, ki, kd = (float(r.get(k) or 0.0) for k in ("kp", "ki", "kd"))
            ref = reference_response(kp, ki, kd, t, open_loop=bool(r.get("open_loop")))
            curves.append((name, t, y, ref))
        if not curves:
            continue
        # As the paper's: long enough to show each response settle (three reference
        # settling times, 2 s at least), not past the run.
        settle = [(runs[n].get("reference") or {}).get("settling_time_s") for n in names]
        span = max([2.0] + [3 * s for s in settle if s is not None])
        t_max = span if duration is None else min(float(duration), span)
        png = step_responses_png(
            curves,
            title=f"Fig. {number}: {caption} (bench and continuous reference)",
            setpoint_m=report.setpoint_m,
            t_max_s=t_max,
            criteria=report.criteria,
        )
        out.append((number, caption, png))
    return out


# -- the worked example ----------------------------------------------------------------------


def worked_example_of(report: Report) -> tuple[list[Any], bytes]:
    """PID 12/15/3 the six ways of ``hilbench.worked_example``, from the run's own scenario
    (its settings): the rows and the plot's PNG."""
    from .settings import scenario_from_mapping
    from .worked_example import worked_example, worked_example_png

    base = scenario_from_mapping(report.data["settings"], source=str(report.json_path))
    rows = worked_example(base, report.criteria)
    duration = _setting(report.json_path, report.data, "run", "duration_s", None)
    t_max = 3.0 if duration is None else min(3.0, float(duration))
    return rows, worked_example_png(rows, setpoint_m=report.setpoint_m, t_max_s=t_max)


WORKED_COLUMNS = [
    "case",
    "hilbench paper options",
    "rise s",
    "settling s",
    "overshoot %",
    "steady state m",
    "prediction: overshoot %",
    "criteria",
]


def worked_rows(rows: list[Any]) -> list[list[str]]:
    out = []
    for r in rows:
        m = r.metrics
        pred = _fmt(r.prediction.overshoot_pct) if r.prediction else f"none: {r.why_not}"
        out.append(
            [
                r.label,
                "-" if r.options is None else (r.options or "(the run's own)"),
                _fmt(m.rise_time_s),
                _fmt(m.settling_time_s),
                _fmt(m.overshoot_pct),
                _fmt(m.steady_state),
                pred,
                "met" if not r.failed else "fails " + ", ".join(r.failed),
            ]
        )
    return out


_WORKED_INTRO = (
    "The paper's PID 12/15/3 from this run's scenario: the continuous reference, the run's "
    "own timing, then a 10 ms ECU, with 20 ms of wire latency, with a 12-bit level sensor, "
    "with a 0-24 V supply; bench runs in virtual time beside the analytic prediction "
    "(coloured: bench; black dashed: prediction)."
)


# -- the parts beside the table --------------------------------------------------------------


def versions() -> list[tuple[str, str]]:
    rows = [("Python", sys.version.split()[0])]
    for name in VERSIONS:
        try:
            rows.append((name, metadata.version(name)))
        except metadata.PackageNotFoundError:
            rows.append((name, "not installed"))
    return rows


def machine() -> list[tuple[str, str]]:
    return [
        ("platform", platform.platform()),
        ("machine", platform.machine()),
        ("processor", platform.processor() or "-"),
        ("cores", str(os.cpu_count())),
        ("host", platform.node()),
    ]


def flatten(data: Any, prefix: str = "") -> list[tuple[str, str]]:
    """A nested JSON value as (dotted path, value) rows."""
    if isinstance(data, dict) and data:
        rows = []
        for k, v in data.items():
            rows += flatten(v, f"{prefix}.{k}" if prefix else str(k))
        return rows
    return [(prefix, json.dumps(data))]


def timing_tables(report: Report) -> list[tuple[str, list[str], list[list[str]]]]:
    """The margin and tune JSONs' margins (and the tune's search), the sweep's summary:
    (title, columns, rows)."""
    tables = []
    for command in ("margin", "tune"):
        if command not in report.extra:
            continue
        path, data = report.extra[command]
        cols = ["controller", "parameter", "base", "tolerance", "passes", "fails", "failed"]
        cols.append("runs")
        rows = [[_plain(m.get(c)) for c in cols] for m in data.get("margins", [])]
        # What each parameter's values are (the JSON's own words where it has them: the
        # latency is the wire's per frame, the base's included, not an amount added to it).
        cols.append("the parameter's value is")
        for m, row in zip(data.get("margins", []), rows, strict=True):
            p = PARAMETERS.get(str(m.get("parameter")))
            row.append(str(m.get("meaning") or (p.meaning if p else "-")))
        tables.append((f"hilbench {command}: margins ({path.name})", cols, rows))
        if command == "tune":
            t = data.get("tune", {})
            flat = [[k, v] for k, v in flatten({k: v for k, v in t.items() if k != "history"})]
            tables.append((f"hilbench tune: search ({path.name})", ["field", "value"], flat))
    if "sweep" in report.extra:
        path, data = report.extra["sweep"]
        rows = [[k, v] for k, v in flatten(data.get("summary", {}))]
        tables.append((f"hilbench sweep: summary ({path.name})", ["field", "value"], rows))
    return tables


def _plain(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _rel(path: Path, start: Path) -> str:
    return Path(os.path.relpath(path.resolve(), start.resolve())).as_posix()


# -- HTML ------------------------------------------------------------------------------------

_CSS = """
body{font:14px/1.4 sans-serif;margin:1.5em auto;max-width:1200px;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.5em}
th,td{border:1px solid #bbb;padding:3px 7px;text-align:left;vertical-align:top}
th{background:#eee} td.meets{background:#d7f5d7} td.fails{background:#f8d3d3}
td.none{color:#777;font-style:italic} img{max-width:100%;border:1px solid #ddd}
figure{margin:1em 0} figcaption{font-weight:bold} code{font-size:12px}
"""


def _e(text: Any) -> str:
    return _html.escape(str(text))


def _html_table(cols: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{_e(c)}</th>" for c in cols)
    body = "".join("<tr>" + "".join(f"<td>{_e(v)}</td>" for v in r) + "</tr>" for r in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _summary_rows(report: Report) -> list[list[str]]:
    rows = []
    for run in report.runs:
        verdicts = run.get("meets_criteria", {})
        rows.append(
            [
                run["name"],
                "open loop"
                if run.get("open_loop")
                else f"{run['kp']:g}/{run['ki']:g}/{run['kd']:g}",
                _verdict(verdicts.get("reference")),
                _verdict(verdicts.get("bench")),
            ]
        )
    return rows


def _criteria_text(c: Criteria) -> str:
    return (
        f"settling time < {c.settling_time_s:g} s (2 % band), overshoot < {c.overshoot_pct:g} %, "
        f"steady-state error < {c.steady_state_error * 100:g} % of the step"
    )


def html(
    report: Report,
    where: Path,
    figures: list[tuple[int, str, bytes]],
    worked: tuple[list[Any], bytes] | None = None,
) -> str:
    """The report as one self-contained HTML page (to be written at ``where``); ``worked``:
    ``worked_example_of(report)``."""
    p = []
    p.append("<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>")
    p.append(f"<title>hilbench report: {_e(report.json_path)}</title><style>{_CSS}</style>")
    p.append("</head><body><h1>hilbench paper: the paper's Table I and Figs. 4-9</h1>")
    p.append(
        f"<p>From <code>{_e(_rel(report.json_path, where.parent))}</code>, made {report.made}."
    )
    p.append(f" Criteria: {_e(_criteria_text(report.criteria))}.</p>")
    p.append("<h2>Verdicts</h2>")
    p.append(_html_table(["run", "gains kp/ki/kd", "reference", "bench"], _summary_rows(report)))
    p.append("<h2>Table I: paper, continuous reference, bench</h2>")
    p.append(
        "<p>Green: meets its criterion; red: fails it; uncoloured: no criterion (rise time). "
        "Deviation: bench minus paper, bench minus reference.</p>"
    )
    cols = ["run", "figure", "paper", "reference", "bench", "bench - paper", "bench - reference"]
    p.append("<table id='table1'><tr>" + "".join(f"<th>{c}</th>" for c in cols) + "</tr>")
    for row in table_rows(report):
        fig = row["figure"]
        tds = [f"<td>{_e(row['run'])}</td>", f"<td>{_e(LABELS[fig][0])}</td>"]
        for src in SOURCES:
            cell = row["cells"][src]
            cls = [_verdict(cell["meets"])] if cell["meets"] is not None else []
            if cell["value"] is None:
                cls.append("none")
            attr = f" class='{' '.join(cls)}'" if cls else ""
            tds.append(f"<td{attr}>{_e(_cell_text(cell, fig))}</td>")
        for src in ("paper", "reference"):
            tds.append(f"<td>{_e(_dev_text(row['deviation'][src], fig))}</td>")
        p.append("<tr>" + "".join(tds) + "</tr>")
    p.append("</table>")
    p.append("<h2>Figs. 4-9: step responses</h2>")
    p.append(
        "<p>Coloured: the bench (the level on the bus, from each run's log); black dashed, on "
        "top: the continuous reference; shaded: the settling band; red dash-dot: the overshoot "
        "limit.</p>"
    )
    for number, caption, png in figures:
        data = base64.b64encode(png).decode("ascii")
        p.append(
            f"<figure><img alt='Fig. {number}' src='data:image/png;base64,{data}'>"
            f"<figcaption>Fig. {number}. {_e(caption)}</figcaption></figure>"
        )
    tables = timing_tables(report)
    p.append("<h2>Timing</h2>")
    if worked is not None:
        rows, png = worked
        p.append(f"<h3>Worked example</h3><p>{_e(_WORKED_INTRO)}</p>")
        p.append(
            _html_table(WORKED_COLUMNS, worked_rows(rows)).replace(
                "<table>", "<table id='worked'>", 1
            )
        )
        data = base64.b64encode(png).decode("ascii")
        p.append(
            f"<figure><img alt='Worked example' src='data:image/png;base64,{data}'>"
            "<figcaption>PID 12/15/3 behind a CAN bus</figcaption></figure>"
        )
    if not tables:
        p.append("<p>No margin or tune JSON given (--margin, --tune).</p>")
    for title, tcols, trows in tables:
        p.append(f"<h3>{_e(title)}</h3>" + _html_table(tcols, trows))
    if "fault-matrix" in report.extra:
        p.append(_fault_matrix_html(report, where))
    p.append("<h2>Logs</h2><ul>")
    for run in report.runs:
        href = _rel(report.log_of(run), where.parent)
        p.append(f"<li>{_e(run['name'])}: <a href='{_e(href)}'>{_e(href)}</a></li>")
    p.append("</ul><h2>Settings (the effective scenario)</h2>")
    p.append("<p>Each run is this scenario with its case's name, gains and mode.</p>")
    p.append(_html_table(["setting", "value"], [list(r) for r in flatten(report.data["settings"])]))
    if "mode" in report.data:
        p.append(_html_table(["mode", "value"], [list(r) for r in flatten(report.data["mode"])]))
    p.append("<h2>Versions and machine</h2>")
    p.append(_html_table(["software", "version"], [list(r) for r in versions()]))
    p.append(_html_table(["machine", ""], [list(r) for r in machine()]))
    p.append("</body></html>\n")
    return "\n".join(p)


def _fault_legend(report: Report) -> tuple[list[str], list[list[str]]]:
    _, data = report.extra["fault-matrix"]
    rows = [
        [f["fault"], ", ".join(f.get("faults") or []) or f"step to {f.get('setpoint_m', '?')} m",
         str(f.get("expected", ""))]
        for f in data["fault_matrix"]["faults"]
    ]  # fmt: skip
    return ["fault", "injected (after the step)", "the ECU must"], rows


_FAULT_INTRO = (
    "Each of the paper's closed-loop controllers under each fault, in virtual time: the "
    "verdict, the measured reaction after the fault's start and the recovery after its end, "
    "each against its deadline (from the ECU the run builds). Green: pass; red: fail (late, "
    "never, or the tank overflowed); grey: the fault never reached the monitor."
)


def _fault_matrix_html(report: Report, where: Path) -> str:
    path, _ = report.extra["fault-matrix"]
    keys, rows = fault_matrix_rows(report)
    p = ["<h2>Fault matrix</h2>"]
    p.append(f"<p>From <code>{_e(_rel(path, where.parent))}</code>. {_e(_FAULT_INTRO)}</p>")
    head = "".join(f"<th>{_e(k)}</th>" for k in ["controller", *keys])
    p.append(f"<table id='fault-matrix'><tr>{head}</tr>")
    for name, cells in rows:
        tds = [f"<td>{_e(name)}</td>"]
        for cell in cells:
            if cell is None:
                tds.append("<td class='none'>not run</td>")
                continue
            cls = _FAULT_CLASS[cell["verdict"]]
            tds.append(
                f"<td class='{cls}' title='{_e(cell['did'])}'>{_e(fault_cell_text(cell))}</td>"
            )
        p.append("<tr>" + "".join(tds) + "</tr>")
    p.append("</table>")
    p.append("<h3>The faults</h3>" + _html_table(*_fault_legend(report)))
    return "\n".join(p)


# -- Markdown --------------------------------------------------------------------------------


def _md_cell(text: Any) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _md_table(cols: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(_md_cell(c) for c in cols) + " |"]
    lines.append("|" + "---|" * len(cols))
    lines += ["| " + " | ".join(_md_cell(v) for v in r) + " |" for r in rows]
    return "\n".join(lines)


def markdown(
    report: Report,
    where: Path,
    pngs: dict[int, Path],
    worked: tuple[list[Any], Path] | None = None,
) -> str:
    """The report as Markdown (written at ``where``; the figures are the files ``pngs``;
    ``worked``: the worked example's rows and its plot's file)."""
    p = ["# hilbench paper: the paper's Table I and Figs. 4-9", ""]
    p.append(f"From `{_rel(report.json_path, where.parent)}`, made {report.made}.")
    p.append(f"Criteria: {_criteria_text(report.criteria)}.")
    p += ["", "## Verdicts", ""]
    p.append(_md_table(["run", "gains kp/ki/kd", "reference", "bench"], _summary_rows(report)))
    p += ["", "## Table I: paper, continuous reference, bench", ""]
    p.append("Each value with its verdict against its criterion (rise time has none).")
    p.append("")
    cols = ["run", "figure", "paper", "reference", "bench", "bench - paper", "bench - reference"]
    rows = []
    for row in table_rows(report):
        fig = row["figure"]
        cells = []
        for src in SOURCES:
            cell = row["cells"][src]
            verdict = _verdict(cell["meets"])
            cells.append(_cell_text(cell, fig) + (f" ({verdict})" if verdict else ""))
        devs = [_dev_text(row["deviation"][s], fig) for s in ("paper", "reference")]
        rows.append([row["run"], LABELS[fig][0], *cells, *devs])
    p.append(_md_table(cols, rows))
    p += ["", "## Figs. 4-9: step responses", ""]
    p.append("Coloured: the bench; black dashed: the continuous reference; shaded: the settling")
    p.append("band; red dash-dot: the overshoot limit.")
    for number, caption, _ in FIGS:
        if number in pngs:
            p += ["", f"![Fig. {number}]({_rel(pngs[number], where.parent)})", ""]
            p.append(f"Fig. {number}. {caption}")
    p += ["", "## Timing", ""]
    if worked is not None:
        wrows, wpng = worked
        p += ["### Worked example", "", _WORKED_INTRO, ""]
        p += [_md_table(WORKED_COLUMNS, worked_rows(wrows)), ""]
        p += [f"![Worked example]({_rel(wpng, where.parent)})", ""]
    tables = timing_tables(report)
    if not tables:
        p.append("No margin or tune JSON given (--margin, --tune).")
    for title, tcols, trows in tables:
        p += [f"### {title}", "", _md_table(tcols, trows), ""]
    if "fault-matrix" in report.extra:
        path, _ = report.extra["fault-matrix"]
        keys, frows = fault_matrix_rows(report)
        p += ["", "## Fault matrix", "", f"From `{_rel(path, where.parent)}`. {_FAULT_INTRO}"]
        p += ["", _md_table(["controller", *keys], [
            [name, *("not run" if c is None else fault_cell_text(c) for c in cells)]
            for name, cells in frows
        ])]  # fmt: skip
        p += ["", "### The faults", "", _md_table(*_fault_legend(report))]
    p += ["", "## Logs", ""]
    for run in report.runs:
        href = _rel(report.log_of(run), where.parent)
        p.append(f"- {run['name']}: [{href}]({href})")
    p += ["", "## Settings (the effective scenario)", ""]
    p += ["Each run is this scenario with its case's name, gains and mode.", ""]
    p.append(_md_table(["setting", "value"], [list(r) for r in flatten(report.data["settings"])]))
    p += ["", "## Versions and machine", ""]
    p.append(_md_table(["software", "version"], [list(r) for r in versions()]))
    p.append("")
    p.append(_md_table(["machine", "value"], [list(r) for r in machine()]))
    return "\n".join(p) + "\n"


# -- JUnit -----------------------------------------------------------------------------------


def junit(report: Report) -> str:
    """The bench's verdicts as JUnit XML: a testcase per run and criterion (classname the
    run, name the criterion), a failure with the figure and the limit where it fails; with
    a fault matrix, a second suite with a testcase per controller and fault (classname the
    controller, name the fault): a failure where the cell failed, skipped where the fault
    never reached the monitor."""
    c = report.criteria
    limits = {
        "settling_time_s": (c.settling_time_s, "s", "settling_time_s"),
        "overshoot_pct": (c.overshoot_pct, "%", "overshoot_pct"),
        "steady_state_error": (c.steady_state_error, "", None),
    }
    suites = ET.Element("testsuites", name="hilbench report")
    suite = ET.SubElement(suites, "testsuite", name=f"hilbench paper: {report.json_path}")
    tests = failures = 0
    for run in report.runs:
        undefined = (run.get("undefined") or {}).get("criteria", {})
        for crit, met in run["criteria_detail"]["bench"].items():
            case = ET.SubElement(suite, "testcase", classname=run["name"], name=crit, time="0")
            tests += 1
            if met:
                continue
            failures += 1
            limit, unit, key = limits.get(crit, (math.nan, "", None))
            value = run["steady_state_error"].get("bench") if key is None else run["bench"].get(key)
            shown = f"none ({undefined.get(crit, 'no figure')})" if value is None else f"{value:g}"
            sep = f" {unit}" if unit else ""
            msg = f"{crit} = {shown}{sep}, limit < {limit:g}{sep}"
            f = ET.SubElement(case, "failure", message=msg, type="criterion")
            f.text = msg
    for el in (suite,):
        el.set("tests", str(tests))
        el.set("failures", str(failures))
        el.set("errors", "0")
    total, total_failures = tests, failures
    if "fault-matrix" in report.extra:
        path, _ = report.extra["fault-matrix"]
        keys, rows = fault_matrix_rows(report)
        fm = ET.SubElement(suites, "testsuite", name=f"hilbench fault-matrix: {path}")
        n = n_failed = n_skipped = 0
        for name, cells in rows:
            for key, cell in zip(keys, cells, strict=True):
                if cell is None:
                    continue
                case = ET.SubElement(fm, "testcase", classname=name, name=key, time="0")
                n += 1
                if cell["verdict"] == "fail":
                    n_failed += 1
                    f = ET.SubElement(case, "failure", message=cell["did"], type="fault")
                    f.text = cell["did"]
                elif cell["verdict"] == "not reachable":
                    n_skipped += 1
                    ET.SubElement(case, "skipped", message=cell["did"])
        fm.set("tests", str(n))
        fm.set("failures", str(n_failed))
        fm.set("errors", "0")
        fm.set("skipped", str(n_skipped))
        total, total_failures = total + n, total_failures + n_failed
    suites.set("tests", str(total))
    suites.set("failures", str(total_failures))
    suites.set("errors", "0")
    ET.indent(suites)
    return '<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(suites, "unicode") + "\n"
