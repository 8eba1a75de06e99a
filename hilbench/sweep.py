"""Sweeps: one bench run per controller and point of a grid of settings, streamed to disk.

A sweep file is TOML (read with the standard library's ``tomllib``)::

    [base]                       # a scenario: the settings of every run (default: the
    run.duration_s = 5.0         # model's, as `hilbench run`'s); tables or dotted keys
    wire.bitrate = 500000        # or a [base.wire] table

    [[controller]]               # zero or more; default: the paper's five closed loops
    name = "PID 12/15/3"         # default "PID kp/ki/kd"
    ecu.kp = 12                  # gains default to 0 in a controller table
    ecu.ki = 15
    ecu.kd = 3
    ecu.derivative_on = "measurement"   # any other setting, for this controller only

    [grid]                       # path = [values...]: the cartesian product, in file order
    "ecu.period_s" = [0.005, 0.01, 0.02]
    "wire.latency_s" = [0.0, 0.002]

A setting's key is its path in the settings model (``hilbench.settings``: ``ecu.period_s``,
``wire.latency_s``, ``plant.A``, ``dbc.resolutions.Level``), applied by the one function
``apply_setting``. Values are TOML numbers, booleans and strings; TOML lists become tuples
for tuple fields; the string ``"none"`` is ``None`` for an optional field
(``sensors.level_period_s = "none"``: the ECU's period). The model's rules apply as in
every command: the sensors follow the ECU's period unless set, and ``wire.<field>`` on a run
without a wire starts from the wire's defaults (no frame time: ``wire.latency_s`` alone is a
pure latency, like ``hilbench run --latency``).

``run_sweep`` hands the runs to any ``concurrent.futures.Executor`` (a process pool, a
thread pool, a Dask client's ``get_executor()``), a bounded number at a time, and writes one
row per finished run to ``sweep.csv`` and ``sweep.jsonl`` as it arrives: the parent keeps
counters only, so memory does not grow with the number of runs. Plots are drawn afterwards
from the CSV (``plot_sweep``).
"""

from __future__ import annotations

import contextlib
import csv
import difflib
import io
import itertools
import json
import math
import os
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pump_dbc
from nodekit.settings import SettingError, field_at, leaves, read_toml, value_at

from .bounds import LOG_BYTES_PER_FRAME
from .errors import BenchError, ConfigError
from .faults import FaultPlan
from .interrupt import deferred
from .metrics import PAPER_CRITERIA, StepMetrics
from .outputs import check_no_symlink, lock_folder, log_started, write_atomic, write_error
from .paper import PAPER_CASES
from .pool import bounded, running, single_threaded_blas, stop_workers
from .scenario import (
    Scenario,
    build_nodes,
    check_scenario,
    run_scenario,
    scenario_database,
    slug,
)
from .settings import RENAMED as _RENAMED

__all__ = [
    "CRITERIA_COLUMNS",
    "METRIC_COLUMNS",
    "PREDICTION_COLUMNS",
    "Controller",
    "Predictor",
    "SweepSize",
    "SweepSpec",
    "SweepSummary",
    "apply_setting",
    "build_scenario",
    "load_sweep",
    "parse_sweep",
    "plot_sweep",
    "read_csv_rows",
    "run_sweep",
    "sweep_inputs",
    "sweep_size",
]

#: ``predictor(scenario)``: the predicted step metrics, or None where no prediction applies.
Predictor = Callable[[Scenario], StepMetrics | None]

#: The figures of each run, from the plant's true level (``RunResult.bench``).
METRIC_COLUMNS = (
    "rise_time_s",
    "settling_time_s",
    "overshoot_pct",
    "steady_state",
    "steady_state_error",
    "undefined",  #: the figures that do not exist, and why: ``figure: reason; ...``
)
#: The paper's verdict: ``failed`` names the criteria not met, space-separated.
CRITERIA_COLUMNS = ("meets_criteria", "failed")
PREDICTION_COLUMNS = tuple(f"pred_{k}" for k in METRIC_COLUMNS) + ("pred_meets_criteria",)
_FIXED = ("run", "controller", "kp", "ki", "kd")
_TAIL = (
    "status",
    *METRIC_COLUMNS,
    *CRITERIA_COLUMNS,
    "bus_load",
    "frames_lost",
    "wall_s",
    *PREDICTION_COLUMNS,
    "error",
)

#: Paths a sweep file does not set: ``name`` comes from the controller; each run has a
#: ``run.channel`` of its own (``_run_job``).
_NOT_SETTINGS = ("name", "run.channel")
_RESOLUTION = "dbc.resolutions."
_GAINS = ("ecu.kp", "ecu.ki", "ecu.kd")


def _keys() -> list[str]:
    """Every key ``apply_setting`` takes (for "did you mean")."""
    keys = [path for path, _, _ in leaves(Scenario) if path not in _NOT_SETTINGS]
    return keys + [f"{_RESOLUTION}{name}" for name in ("Level", "Speed", "Voltage")]


def _unknown(key: str, why: str = "") -> ConfigError:
    if key in _RENAMED:
        return ConfigError(f"{key!r} is now {_RENAMED[key]!r} (a path in the settings model)")
    if key.startswith("resolution."):
        return ConfigError(f"{key!r} is now {_RESOLUTION + key.partition('.')[2]!r}")
    close = difflib.get_close_matches(key, _keys(), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return ConfigError(
        f"unknown setting {key!r}{hint}: a path in the settings model "
        "(hilbench scenario --help lists them)"
    )


def apply_setting(scenario: Scenario, key: str, value: Any) -> Scenario:
    """``scenario`` with one setting changed: ``key`` is its dotted path in the settings
    model (``ecu.period_s``, ``dbc.resolutions.Level`` for one signal's scale); ``value``
    is as TOML gives it (lists become tuples; ``"none"`` is None for an optional field). A
    one-line ``ConfigError`` naming the key for an unknown key or a value of the wrong type
    or range."""
    if key in _NOT_SETTINGS or key in _RENAMED or key.startswith("resolution."):
        raise _unknown(key)
    try:
        field_at(Scenario, key)
    except SettingError:
        raise _unknown(key) from None
    return scenario.with_settings([(key, value)])


def build_scenario(base: Scenario, name: str, settings: Mapping[str, Any]) -> Scenario:
    """``base`` with ``settings`` applied in order, named ``name``."""
    s = base.with_settings([("name", name)])
    for key, value in settings.items():
        s = apply_setting(s, key, value)
    return s


# -- the sweep file --------------------------------------------------------------------------


@dataclass(frozen=True)
class Controller:
    """One controller of a sweep: its name and its own settings (gains included)."""

    name: str
    settings: tuple[tuple[str, Any], ...]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file. ``grid``: (key, values) in file order; the runs are the
    cartesian product of the values (first key outermost), each with every controller."""

    source: str
    base: tuple[tuple[str, Any], ...] = ()
    controllers: tuple[Controller, ...] = ()
    grid: tuple[tuple[str, tuple[Any, ...]], ...] = ()
    base_scenario: Scenario = field(default_factory=Scenario, repr=False)

    @property
    def swept(self) -> tuple[str, ...]:
        return tuple(k for k, _ in self.grid)

    @property
    def points(self) -> int:
        return math.prod(len(v) for _, v in self.grid)

    @property
    def total(self) -> int:
        return self.points * len(self.controllers)

    def columns(self) -> tuple[str, ...]:
        """The header of ``sweep.csv``: run index, controller, gains, every swept setting,
        then status, metrics, verdict, wire, wall time, prediction and error."""
        return (*_FIXED, *(k for k in self.swept if k not in _FIXED), *_TAIL)

    def reference(self, key: str) -> Any:
        """The value a plot holds ``key`` at while another setting varies: the base's (or
        ``hilbench run``'s default) when it is one of the grid's values, else the first."""
        values = dict(self.grid)[key]
        base = dict(self.base)
        if key in base:
            candidate = base[key]
        else:
            try:
                candidate = _lookup(build_scenario(self.base_scenario, "", dict(self.base)), key)
            except ConfigError:
                candidate = None
        return values[values.index(candidate)] if candidate in values else values[0]

    def runs(self) -> Iterator[tuple[Controller, dict[str, Any]]]:
        """(controller, swept settings) per run, in run-index order, lazily."""
        keys = self.swept
        for combo in itertools.product(*(v for _, v in self.grid)):
            point = dict(zip(keys, combo))
            for c in self.controllers:
                yield c, point

    def base_scenario_of_file(self) -> Scenario:
        """The scenario every run starts from: the model's defaults with the file's
        ``[base]`` applied (a run's controller and grid point go on top)."""
        return build_scenario(self.base_scenario, self.base_scenario.label, dict(self.base))

    def settings(self) -> dict[str, Any]:
        """JSON-ready: what the file asked for."""
        return {
            "source": self.source,
            "base": dict(self.base),
            "controllers": [{"name": c.name, **dict(c.settings)} for c in self.controllers],
            "grid": {k: list(v) for k, v in self.grid},
        }


def _lookup(scenario: Scenario, key: str) -> Any:
    value = value_at(scenario, key)
    return getattr(value, "value", value)  # an enum as the value a file gives


def _flatten(table: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested TOML tables (``wire.bitrate = ...``, ``[base.wire]``) as dotted keys."""
    flat: dict[str, Any] = {}
    for k, v in table.items():
        if isinstance(v, dict):
            flat.update(_flatten(v, f"{prefix}{k}."))
        else:
            flat[f"{prefix}{k}"] = v
    return flat


def _paper_controllers() -> tuple[Controller, ...]:
    return tuple(
        Controller(c.name, (("ecu.kp", c.kp), ("ecu.ki", c.ki), ("ecu.kd", c.kd)))
        for c in PAPER_CASES
        if not c.open_loop
    )


def parse_sweep(data: Mapping[str, Any], source: str = "<sweep>") -> SweepSpec:
    """A sweep spec from parsed TOML; every error is one ``ConfigError`` line naming
    ``source``, the table and the key."""
    base_s = Scenario()
    raw_controllers = _checked_tables(data, source)
    base = _flatten(data.get("base", {}))
    checked = base_s
    for key, value in base.items():
        checked = _checked_setting(source, "base", key, value, checked)
    grid = [
        (key, _grid_values(source, key, values, checked))
        for key, values in _flatten(data.get("grid", {})).items()
    ]
    swept = {k for k, _ in grid}
    controllers: list[Controller] = []
    for n, raw in enumerate(raw_controllers, 1):
        controllers.append(_parse_controller(source, n, raw, checked, swept, controllers))
    if not controllers:
        controllers = _default_controllers(source, swept)
    return SweepSpec(source, tuple(base.items()), tuple(controllers), tuple(grid), base_s)


def _sweep_error(source: str, table: str, key: str | None, what: str) -> ConfigError:
    """The one-line error of a sweep file: ``source: [table] key: what``."""
    return ConfigError(f"{source}: [{table}]{' ' + key if key else ''}: {what}")


def _checked_tables(data: Mapping[str, Any], source: str) -> list[dict[str, Any]]:
    """The file's raw ``[[controller]]`` tables, once its top level is known good: only
    ``[base]``, ``[grid]`` (tables) and ``[[controller]]`` (an array of tables)."""
    for name in data:
        if name not in ("base", "grid", "controller"):
            raise _sweep_error(
                source,
                name,
                None,
                "unknown table (a sweep file has [base], [grid] and [[controller]])",
            )
    if not isinstance(data.get("base", {}), dict):
        raise _sweep_error(source, "base", None, "must be a table")
    if not isinstance(data.get("grid", {}), dict):
        raise _sweep_error(source, "grid", None, "must be a table")
    raw_controllers = data.get("controller", [])
    if not (
        isinstance(raw_controllers, list) and all(isinstance(c, dict) for c in raw_controllers)
    ):
        raise _sweep_error(source, "controller", None, "must be [[controller]] tables")
    return raw_controllers


def _checked_setting(source: str, table: str, key: str, value: Any, scenario: Scenario) -> Scenario:
    """``scenario`` with one setting of ``[table]`` applied and checked as far as a run
    would check it, so that a bad value is refused once here, not as a failed row per run."""
    if key in _NOT_SETTINGS or key == "dbc.resolutions":
        raise _sweep_error(
            source,
            table,
            key,
            {
                "name": "name is a controller's ([[controller]] name = ...)",
                "run.channel": "each run of a sweep has a virtual-time channel of its own",
                "dbc.resolutions": "set it signal by signal: dbc.resolutions.<signal> = [...]",
            }[key],
        )
    try:
        changed = apply_setting(scenario, key, value)
        _check_resources(changed, key)
        return changed
    except BenchError as err:
        text = str(err)
        raise _sweep_error(source, table, key, text.removeprefix(f"{key}: ")) from None


def _check_resources(changed: Scenario, key: str) -> None:
    """After setting ``key``: what it names exists (a ``BenchError`` if not). For a DBC
    key, the file exists and carries the contract, and the signal exists and its new length
    fits; for ``faults``, the messages and the nodes the faults name exist."""
    if key.startswith(_RESOLUTION) or key == "dbc.file":
        scenario_database(changed)
    elif key == "faults":
        try:
            FaultPlan(changed.faults, scenario_database(changed)).check(
                build_nodes(changed).in_order()
            )
        except ValueError as err:
            raise ConfigError(str(err)) from None


def _grid_values(source: str, key: str, values: Any, base: Scenario) -> tuple[Any, ...]:
    """The values ``[grid]`` lists for ``key``, each checked on ``base`` and coerced as the
    model holds it; a non-empty list of distinct values (as their CSV cells)."""
    if not isinstance(values, list) or not values:
        raise _sweep_error(
            source, "grid", key, f"expected a non-empty list of values, got {values!r}"
        )
    coerced = []
    for v in values:
        one = _checked_setting(source, "grid", key, v, base)
        coerced.append(_lookup(one, key))
    texts = [_cell(v) for v in coerced]
    if len(set(texts)) != len(texts):
        dup = next(t for t in texts if texts.count(t) > 1)
        raise _sweep_error(source, "grid", key, f"the value {dup} is listed twice")
    return tuple(coerced)


def _parse_controller(
    source: str,
    n: int,
    raw: Mapping[str, Any],
    base: Scenario,
    swept: set[str],
    earlier: Sequence[Controller],
) -> Controller:
    """The ``n``-th ``[[controller]]`` table (from 1): its settings checked on ``base``,
    gains it leaves unset (and the grid does not sweep) at 0, a name of its own (given, or
    ``PID kp/ki/kd``, or ``controller n`` when a gain is swept) not among ``earlier``."""
    table = f"controller {n}"
    settings = _flatten(raw)
    name = settings.pop("name", None)
    if name is not None and not isinstance(name, str):
        raise _sweep_error(source, table, "name", f"expected a string, got {name!r}")
    for gain in _GAINS:
        if gain not in settings and gain not in swept:
            settings[gain] = 0.0
    scenario = base
    for key, value in settings.items():
        if key in swept:
            raise _sweep_error(source, table, key, "is also swept in [grid]: set it in one place")
        scenario = _checked_setting(source, table, key, value, scenario)
    if name is None:
        e = scenario.ecu
        name = f"PID {e.kp:g}/{e.ki:g}/{e.kd:g}" if not swept & set(_GAINS) else f"controller {n}"
    if any(c.name == name for c in earlier):
        raise _sweep_error(source, table, "name", f"{name!r} names two controllers")
    return Controller(name, tuple(settings.items()))


def _default_controllers(source: str, swept: set[str]) -> list[Controller]:
    """The paper's closed loops, for a file with no ``[[controller]]``; they set all three
    gains, so a grid that sweeps one is refused."""
    for key in _GAINS:
        if key in swept:
            raise _sweep_error(
                source,
                "grid",
                key,
                "the default controllers (the paper's) set "
                "their gains: sweep a gain with [[controller]] tables that "
                "leave it out",
            )
    return list(_paper_controllers())


def sweep_inputs(spec: SweepSpec) -> dict[str, Path | None]:
    """The files the runs of ``spec`` read (DBCs, key files), wherever the file sets them:
    ``[base]``, a controller or the grid (for ``hilbench.outputs.claim``)."""
    files: dict[str, Path | None] = {}
    base = spec.base_scenario_of_file()
    files["the DBC"] = Path(base.dbc.file or pump_dbc.DBC_PATH)
    if base.ecu.key_file is not None:
        files["the key file"] = Path(base.ecu.key_file)
    settings = [*((f"[[controller]] {c.name}", c.settings) for c in spec.controllers)]
    settings += [(f"[grid] {k}", tuple((k, v) for v in values)) for k, values in spec.grid]
    for where, pairs in settings:
        for n, (key, value) in enumerate(pairs):
            if key in ("dbc.file", "ecu.key_file") and isinstance(value, str):
                files[f"{where} {key} ({n + 1})"] = Path(value)
    return files


# -- its size, before it runs ----------------------------------------------------------------

#: Settings that change how many frames a run sends: its length, the nodes' periods, the
#: DBC (its cycle times). Nothing else does (gains, the wire, the plant, the faults).
_SIZED = ("run.", "ecu.period_s", "ecu.phase_s", "sensors.", "dbc.")


@dataclass(frozen=True)
class SweepSize:
    """What a sweep is about to make, estimated (``hilbench.bounds``) before it runs."""

    runs: int
    frames: float  #: frames over every run (what each run simulates)

    @property
    def log_bytes(self) -> float:
        """The logs' size, if kept (``--logs``)."""
        return self.frames * LOG_BYTES_PER_FRAME


def sweep_size(spec: SweepSpec) -> SweepSize:
    """Every run's frames, summed, from the runs' own schedules (``check_scenario``), each
    distinct schedule built once; a run over its bounds (``run.max_frames``, too short to
    measure) refuses the whole sweep here, a ``ConfigError`` naming the file and the run.
    Only the swept settings that change a run's frames (``_SIZED``) are walked; the rest
    of the grid multiplies. A run whose settings are refused counts as if it ran."""
    sized = [(k, v) for k, v in spec.grid if k.startswith(_SIZED)]
    repeat = math.prod(len(v) for k, v in spec.grid if not k.startswith(_SIZED))
    cache: dict[Any, float] = {}
    frames = 0.0
    for combo in itertools.product(*(v for _, v in sized)):
        point = dict(zip((k for k, _ in sized), combo))
        for c in spec.controllers:
            settings = {**dict(spec.base), **dict(c.settings), **point}
            try:
                s = build_scenario(spec.base_scenario, c.name, settings)
            except ConfigError:
                continue
            key = (s.ecu.period_s, s.ecu.phase_s, s.sensors, s.dbc, s.run)
            if key not in cache:
                try:
                    cache[key] = check_scenario(s).frames
                except ConfigError as err:
                    where = ", ".join(f"{k} = {_cell(v)}" for k, v in point.items())
                    run = f"{c.name}{' at ' + where if where else ''}"
                    raise ConfigError(f"{spec.source}: {run}: {err}") from None
            frames += cache[key] * repeat
    return SweepSize(spec.total, frames)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and parse a sweep file (``ConfigError`` naming it if it cannot be read)."""
    try:
        data, _ = read_toml(path)
    except SettingError as err:
        raise ConfigError(str(err)) from None
    return parse_sweep(data, str(path))


# -- one run (in a worker) -------------------------------------------------------------------


@dataclass(frozen=True)
class _Job:
    """What a worker needs for one run: small, picklable, nothing of the parent's."""

    index: int
    controller: str
    point: tuple[tuple[str, Any], ...]
    scenario: Scenario | None
    error: str | None
    log: str | None  #: keep the candump log here; None: no log (``os.devnull``)
    predictor: Predictor | None


def _figures(m: StepMetrics, target: float, prefix: str = "") -> dict[str, Any]:
    row: dict[str, Any] = {f"{prefix}{k}": v for k, v in m.figures().items()}
    sse = m.steady_state_error(target)
    row[f"{prefix}steady_state_error"] = None if math.isnan(sse) else sse
    row[f"{prefix}undefined"] = m.reasons_text() or None
    return row


def _worker_tag() -> str:
    """This process and thread: runs at once in one process (a thread pool, a Dask worker's
    threads) must not share a virtual-time channel, where they would see each other's frames.
    The channel is not in the log (candump lines name python-can's default, vcan0)."""
    return f"hilbench-sweep-{os.getpid()}-{threading.get_ident()}"


def _run_job(job: _Job) -> dict[str, Any]:
    """One sweep row. A run that raises is a row with the error, never an exception."""
    s = job.scenario
    row: dict[str, Any] = {
        "run": job.index,
        "controller": job.controller,
        "kp": s.ecu.kp if s else None,
        "ki": s.ecu.ki if s else None,
        "kd": s.ecu.kd if s else None,
        **dict(job.point),
    }
    if s is None:
        return {**row, "status": "error", "error": job.error}
    single_threaded_blas()  # whatever the executor: see hilbench.pool
    log = job.log if job.log is not None else os.devnull  # no log: none is written at all
    t0 = time.perf_counter()
    try:
        with running():
            result = run_scenario(s.with_settings([("run.channel", _worker_tag())]), log)
    except Exception as err:
        return {
            **row,
            "status": "error",
            "wall_s": time.perf_counter() - t0,
            "error": f"{type(err).__name__}: {err}".splitlines()[0],
        }
    wall = time.perf_counter() - t0
    checks = PAPER_CRITERIA.check(result.bench, s.run.setpoint_m)
    row.update(
        status="ok",
        **_figures(result.bench, s.run.setpoint_m),
        meets_criteria=all(checks.values()),
        failed=" ".join(k for k, ok in checks.items() if not ok),
        wall_s=wall,
    )
    if result.wire is not None:
        row.update(bus_load=result.wire["load"], frames_lost=result.wire["lost"])
    if job.predictor is not None:
        try:
            pred = job.predictor(s)
        except Exception as err:
            row["error"] = f"predictor: {type(err).__name__}: {err}".splitlines()[0]
        else:
            if pred is not None:
                row.update(
                    _figures(pred, s.run.setpoint_m, "pred_"),
                    pred_meets_criteria=PAPER_CRITERIA.met(pred, s.run.setpoint_m),
                )
    return row


# -- rows on disk ----------------------------------------------------------------------------


def _cell(value: Any) -> str:
    """A CSV cell: floats round-trip (repr), None and NaN are empty, lists are JSON."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list | tuple):
        return json.dumps(value)
    return repr(value) if isinstance(value, float) else str(value)


def _json_value(value: Any) -> Any:
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, tuple):
        return [_json_value(v) for v in value]
    return value


_INT_COLUMNS = {"run", "frames_lost"}
_BOOL_COLUMNS = {"meets_criteria", "pred_meets_criteria"}
_STR_COLUMNS = {"controller", "status", "failed", "error", "undefined", "pred_undefined"}


def read_csv_rows(path: str | Path, spec: SweepSpec) -> Iterator[dict[str, Any]]:
    """The rows of ``sweep.csv``, typed back (as in ``sweep.jsonl``): numbers, booleans,
    None for empty cells, and each swept setting as the grid's own value."""
    swept = {k: {_cell(v): _json_value(v) for v in values} for k, values in spec.grid}
    with open(path, newline="", encoding="utf-8") as f:
        for raw in csv.DictReader(f):
            row: dict[str, Any] = {}
            for k, text in raw.items():
                if k in swept and k not in _FIXED:
                    row[k] = swept[k][text]
                elif text == "":
                    row[k] = None
                elif k in _STR_COLUMNS:
                    row[k] = text
                elif k in _BOOL_COLUMNS:
                    row[k] = text == "true"
                elif k in _INT_COLUMNS:
                    row[k] = int(text)
                else:
                    row[k] = float(text)
            yield row


class _Writer:
    """``sweep.csv`` and ``sweep.jsonl``, one row each per finished run, each row written
    whole to both files or to neither: one ``os.write`` of the row's bytes per file, under
    ``deferred`` (a signal waits for the row to be written), and a write that fails (a full
    disk) cuts both files back to the rows before it and raises one ``OutputError`` line."""

    def __init__(self, out: Path, columns: Sequence[str]) -> None:
        self.csv_path, self.jsonl_path = out / "sweep.csv", out / "sweep.jsonl"
        self.columns = tuple(columns)
        self.rows = 0
        self._fds: list[int] = []
        for path in (self.csv_path, self.jsonl_path):
            check_no_symlink(path)
            try:
                self._fds.append(
                    os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o666)
                )
            except OSError as err:
                self.close()
                raise write_error(path, err) from err
            log_started(path)
        self._ends = [0, 0]
        self._append(self._csv_line(self.columns), b"")

    @staticmethod
    def _csv_line(cells: Sequence[str]) -> bytes:
        buf = io.StringIO()
        csv.writer(buf).writerow(cells)
        return buf.getvalue().encode("utf-8")

    def _append(self, csv_bytes: bytes, jsonl_bytes: bytes) -> None:
        with deferred():
            for n, (fd, data, path) in enumerate(
                zip(self._fds, (csv_bytes, jsonl_bytes), (self.csv_path, self.jsonl_path))
            ):
                try:
                    view = memoryview(data)
                    while view:
                        view = view[os.write(fd, view) :]
                except OSError as err:
                    for m in range(n + 1):  # back to the last row both files hold
                        with contextlib.suppress(OSError):
                            os.ftruncate(self._fds[m], self._ends[m])
                    raise write_error(path, err, f"(it holds the {self.rows} rows before)") from err
            self._ends = [self._ends[0] + len(csv_bytes), self._ends[1] + len(jsonl_bytes)]

    def write(self, row: Mapping[str, Any]) -> None:
        self._append(
            self._csv_line([_cell(row.get(k)) for k in self.columns]),
            (json.dumps({k: _json_value(row.get(k)) for k in self.columns}) + "\n").encode(),
        )
        self.rows += 1

    def close(self) -> None:
        for fd in self._fds:
            os.close(fd)
        self._fds = []


# -- the sweep -------------------------------------------------------------------------------


@dataclass
class SweepSummary:
    """What a sweep did: counts only (the rows are on disk)."""

    runs: int
    errors: int
    passed: dict[str, int]  #: per controller: runs that met the paper's criteria
    ran: dict[str, int]  #: per controller: runs done (errors included)
    wall_s: float
    csv: Path
    jsonl: Path
    json: Path
    plots: list[Path] = field(default_factory=list)

    @property
    def runs_per_s(self) -> float:
        return self.runs / self.wall_s if self.wall_s > 0 else math.nan

    def to_dict(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "errors": self.errors,
            "passed": self.passed,
            "ran": self.ran,
            "wall_s": self.wall_s,
            "runs_per_s": self.runs_per_s,
        }


def _jobs(spec: SweepSpec, out: Path, logs: bool, predictor: Predictor | None) -> Iterator[_Job]:
    for index, (controller, point) in enumerate(spec.runs()):
        settings = {**dict(spec.base), **dict(controller.settings), **point}
        scenario: Scenario | None = None
        error = None
        try:
            scenario = build_scenario(spec.base_scenario, controller.name, settings)
        except ConfigError as err:
            error = f"ConfigError: {err}"
        stem = f"{index:06d}-{slug(controller.name)}"
        fmt = (scenario or spec.base_scenario).log
        log = str(fmt.path(out / "runs", stem)) if logs else None
        yield _Job(index, controller.name, tuple(point.items()), scenario, error, log, predictor)


def run_sweep(
    spec: SweepSpec,
    out_dir: str | Path,
    *,
    executor: Executor | None = None,
    predictor: Predictor | None = None,
    progress: Callable[[int, int], None] | None = None,
    logs: bool = False,
    plot: bool = True,
    window: int | None = None,
) -> SweepSummary:
    """Run every (grid point, controller) of ``spec``; rows to ``out_dir/sweep.csv`` and
    ``sweep.jsonl`` as runs finish (with their run index: the order is the executor's),
    a summary to ``sweep.json``, then the plots (``plot``) from the CSV.

    ``executor``: any ``concurrent.futures.Executor`` (None: one after the other, here); at
    most ``window`` runs (default: twice the executor's workers, or 4) are with it at a
    time. ``predictor(scenario)`` runs in the worker after the run (so for a process pool
    it must be picklable: a module-level function); None from it leaves the prediction
    columns empty. ``progress(done, total)`` is called after each row. ``logs``: keep each
    run's candump log under ``out_dir/runs/`` (default: none is written)."""
    out = Path(out_dir)
    with lock_folder(out):  # one writer per folder (the command holds it already)
        return _run_sweep(spec, out, executor, predictor, progress, logs, plot, window)


def _run_sweep(
    spec: SweepSpec,
    out: Path,
    executor: Executor | None,
    predictor: Predictor | None,
    progress: Callable[[int, int], None] | None,
    logs: bool,
    plot: bool,
    window: int | None,
) -> SweepSummary:
    try:
        if logs:
            check_no_symlink(out / "runs", out)
            (out / "runs").mkdir(exist_ok=True)
    except OSError as err:
        raise ConfigError(f"--out: cannot create {err.filename}: {err.strerror}") from None
    writer = _Writer(out, spec.columns())
    passed = {c.name: 0 for c in spec.controllers}
    ran = dict(passed)
    errors = done = 0
    total = spec.total
    jobs = _jobs(spec, out, logs, predictor)
    t0 = time.perf_counter()

    def add(row: dict[str, Any]) -> None:
        nonlocal done, errors
        writer.write(row)
        done += 1
        ran[row["controller"]] += 1
        errors += row["status"] == "error"
        passed[row["controller"]] += bool(row.get("meets_criteria"))
        if progress is not None:
            progress(done, total)

    results: bounded[dict[str, Any]] | None = None
    try:
        if executor is None:
            for job in jobs:
                with deferred():  # a signal after the run's last instant: its row is kept
                    add(_run_job(job))
        else:
            workers = getattr(executor, "_max_workers", None) or 2
            results = bounded(executor, _run_job, jobs, window or 2 * workers)
            for _, row in results:
                add(row)
    except KeyboardInterrupt as err:
        if results is not None and executor is not None:
            # Stop the runs under way (a signal to this process alone does not reach the
            # workers), and keep the row of every run that finished all the same.
            for _, row in results.drain(lambda: stop_workers(executor)):
                add(row)
        rows = f"{writer.rows} row{'' if writer.rows == 1 else 's'}"
        err.args = (f"{writer.csv_path} holds {rows}, one per run that finished",)
        raise
    finally:
        writer.close()
    wall = time.perf_counter() - t0
    summary = SweepSummary(
        done, errors, passed, ran, wall, writer.csv_path, writer.jsonl_path, out / "sweep.json"
    )
    if plot:
        summary.plots = plot_sweep(spec, writer.csv_path, out)
    criteria = {
        "settling_time_s": PAPER_CRITERIA.settling_time_s,
        "overshoot_pct": PAPER_CRITERIA.overshoot_pct,
        "steady_state_error": PAPER_CRITERIA.steady_state_error,
    }
    write_atomic(
        summary.json,
        json.dumps(
            {
                "settings": spec.base_scenario_of_file().resolved().to_dict(),
                "sweep": _json_value_deep(spec.settings()),
                "criteria": criteria,
                "columns": list(spec.columns()),
                "summary": summary.to_dict(),
                "rows": {"csv": writer.csv_path.name, "jsonl": writer.jsonl_path.name},
                "plots": [p.name for p in summary.plots],
            },
            indent=2,
        )
        + "\n",
    )
    return summary


def _json_value_deep(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_value_deep(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_value_deep(v) for v in value]
    return _json_value(value)


# -- plots -----------------------------------------------------------------------------------

#: (column, axis label, criterion line, scale to the plotted unit)
_PANELS = (
    ("rise_time_s", "rise time (s)", None, 1.0),
    ("settling_time_s", "settling time (s)", PAPER_CRITERIA.settling_time_s, 1.0),
    ("overshoot_pct", "overshoot (%)", PAPER_CRITERIA.overshoot_pct, 1.0),
    (
        "steady_state_error",
        "steady-state error (%)",
        PAPER_CRITERIA.steady_state_error * 100,
        100.0,
    ),
)


#: The letter of each failed criterion on a pass/fail map.
_LETTERS = {"settling_time_s": "T", "overshoot_pct": "O", "steady_state_error": "E"}


def _axis(values: Sequence[Any]) -> tuple[list[float], list[str] | None]:
    """x positions of a setting's values: the numbers themselves, or 0, 1, ... with labels."""
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return [float(v) for v in values], None
    return list(range(len(values))), [_cell(v) for v in values]


def plot_sweep(spec: SweepSpec, csv_path: str | Path, out_dir: str | Path) -> list[Path]:
    """PNGs from ``sweep.csv`` (read once, streaming; only the rows a plot shows are kept):

    - per swept setting ``sweep-<key>.png``: each metric against it, one line per
      controller, the paper's criteria as dashed lines; the other swept settings are held at
      their reference value (``SweepSpec.reference``);
    - per pair of swept settings ``sweep-passfail-<a>-<b>.png``: one map per controller,
      green where the run met the paper's criteria, red (letters: which failed) where not,
      grey where the run was an error; other settings at their reference value.
    """
    import matplotlib

    matplotlib.use("Agg")  # before pyplot is imported (by the helpers that draw)
    from matplotlib.colors import ListedColormap

    out = Path(out_dir)
    keys = spec.swept
    if not keys:
        return []
    ref = {k: _cell(spec.reference(k)) for k in keys}
    pairs = list(itertools.combinations(keys, 2))
    lines, cells = _plotted_rows(csv_path, keys, ref, pairs)
    paths = [_plot_metrics(spec, key, ref, lines, out) for key in keys]
    cmap = ListedColormap(["0.75", "tab:red", "tab:green"])
    paths += [
        _plot_passfail(spec, n, a, b, ref, cells, cmap, out) for n, (a, b) in enumerate(pairs)
    ]
    return paths


#: (swept key, controller, value cell) -> the row's metric cells, for ``_plot_metrics``.
_Lines = dict[tuple[str, str, str], dict[str, Any]]
#: (pair index, controller, cell of a, cell of b) -> (verdict, failed), for ``_plot_passfail``.
_Cells = dict[tuple[int, str, str, str], tuple[str, str]]


def _plotted_rows(
    csv_path: str | Path,
    keys: Sequence[str],
    ref: Mapping[str, str],
    pairs: Sequence[tuple[str, str]],
) -> tuple[_Lines, _Cells]:
    """One streaming pass over ``sweep.csv`` keeping only the rows a plot shows: those off
    the reference (``ref``, as cells) in at most one swept key (the metric lines) and those
    off it in at most the two keys of a pair (the pass/fail maps)."""
    lines: _Lines = {}
    cells: _Cells = {}
    with open(csv_path, newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            off = [k for k in keys if row[k] != ref[k]]
            if len(off) <= 1:
                for k in keys:
                    if not off or off == [k]:
                        lines[(k, row["controller"], row[k])] = {c: row[c] for c, *_ in _PANELS}
            if len(off) <= 2:
                for n, (a, b) in enumerate(pairs):
                    if set(off) <= {a, b}:
                        cells[(n, row["controller"], row[a], row[b])] = (
                            row["status"] if row["status"] == "error" else row["meets_criteria"],
                            row["failed"],
                        )
    return lines, cells


def _plot_metrics(
    spec: SweepSpec, key: str, ref: Mapping[str, str], lines: _Lines, out: Path
) -> Path:
    """``sweep-<key>.png`` in ``out``: each metric panel against ``key``, one line per
    controller, the paper's criterion dashed; returns its path."""
    import matplotlib.pyplot as plt

    keys = spec.swept
    values = dict(spec.grid)[key]
    names = [c.name for c in spec.controllers]
    xs, labels = _axis(values)
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), dpi=100, sharex=True)
    for ax, (col, label, line, scale) in zip(axes.flat, _PANELS):
        for name in names:
            ys = []
            for v in values:
                text = lines.get((key, name, _cell(v)), {}).get(col, "")
                ys.append(float(text) * scale if text else math.nan)
            ax.plot(xs, ys, marker="o", ms=3, lw=1.2, label=name)
        if line is not None:
            ax.axhline(line, color="k", ls="--", lw=0.8, label="paper's criterion")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        # Ticks at the swept values only, each as the sweep file wrote it, turned so that
        # close values (0.002 and 0.005 on a 0-0.02 axis) do not run into each other.
        ax.set_xticks(xs, labels if labels is not None else [f"{v:g}" for v in values])
        ax.tick_params(axis="x", labelrotation=45, labelsize=8)
    for ax in axes[1]:
        ax.set_xlabel(key)
    others = ", ".join(f"{k} = {ref[k]}" for k in keys if k != key)
    fig.suptitle(
        f"{spec.source}: metrics against {key}" + (f" ({others})" if others else ""), fontsize=9
    )
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    try:
        return write_atomic(out / f"sweep-{slug(key)}.png", lambda f: fig.savefig(f, format="png"))
    finally:
        plt.close(fig)


def _plot_passfail(
    spec: SweepSpec,
    n: int,
    a: str,
    b: str,
    ref: Mapping[str, str],
    cells: _Cells,
    cmap: Any,
    out: Path,
) -> Path:
    """``sweep-passfail-<a>-<b>.png`` in ``out`` for the ``n``-th pair of swept keys: one
    map per controller (up to three a row), unused panels blank; returns its path."""
    import matplotlib.pyplot as plt

    keys = spec.swept
    grid = dict(spec.grid)
    names = [c.name for c in spec.controllers]
    cols = min(len(names), 3)
    rows_n = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(4 * cols, 3.3 * rows_n), dpi=100, squeeze=False)
    for ax, name in itertools.zip_longest(axes.flat, names):
        if name is None:
            ax.axis("off")
            continue
        _passfail_map(ax, name, n, a, grid[a], b, grid[b], cells, cmap)
    others = ", ".join(f"{k} = {ref[k]}" for k in keys if k not in (a, b))
    fig.suptitle(
        "paper's criteria: green met, red not (T settling time, O overshoot, "
        "E steady-state error), grey error" + (f"; {others}" if others else ""),
        fontsize=8,
    )
    fig.tight_layout()
    path = out / f"sweep-passfail-{slug(a)}-{slug(b)}.png"
    try:
        return write_atomic(path, lambda f: fig.savefig(f, format="png"))
    finally:
        plt.close(fig)


def _passfail_map(
    ax: Any,
    name: str,
    n: int,
    a: str,
    xa: Sequence[Any],
    b: str,
    ya: Sequence[Any],
    cells: _Cells,
    cmap: Any,
) -> None:
    """One controller's map on ``ax``: ``a`` across, ``b`` up; grey an error, red (with the
    letters of the criteria it failed) not met, green met, blank where no run was kept."""
    z = [[math.nan] * len(xa) for _ in ya]
    for i, vb in enumerate(ya):
        for j, va in enumerate(xa):
            got = cells.get((n, name, _cell(va), _cell(vb)))
            if got is None:
                continue
            verdict, failed = got
            z[i][j] = {"error": 0, "true": 2}.get(verdict, 1)
            if verdict == "false":
                letters = "".join(_LETTERS.get(w, "?") for w in failed.split())
                ax.text(j, i, letters, ha="center", va="center", fontsize=7)
    ax.imshow(z, cmap=cmap, vmin=0, vmax=2, origin="lower", aspect="auto")
    ax.set_xticks(range(len(xa)), [_cell(v) for v in xa], fontsize=7, rotation=45)
    ax.set_yticks(range(len(ya)), [_cell(v) for v in ya], fontsize=7)
    ax.set_xlabel(a, fontsize=8)
    ax.set_ylabel(b, fontsize=8)
    ax.set_title(name, fontsize=9)
