"""The settings model: one bench run described once, as nested sections.

A ``Scenario`` is the whole description of a run. Its sections are declared where they
belong (``nodekit.settings`` is how), each field once, with its unit in its name, its
default, its documentation and its check:

=================  =========================================  ===========================
section            what                                       declared in
=================  =========================================  ===========================
``[run]``          run length, the step, virtual-time bus     ``hilbench.settings``
``[ecu]``          the controller, its period and phase       ``firmware_sim.EcuConfig``
``[ecu.monitors]`` the fail-safe monitors                     ``firmware_sim.MonitorConfig``
``[plant]``        the paper's motor and tank parameters      ``plant_sim.PumpTankParams``
``[tank]``         the tank's top and floor                   ``plant_sim.TankConfig``
``[actuator]``     the pump's supply and driver watchdog      ``plant_sim.ActuatorConfig``
``[sensors]``      the sensors' periods, ADC and noise        ``plant_sim.SensorConfig``
``[wire]``         bitrate, latency, jitter, loss (optional)  ``hilbench.wire.WireConfig``
``[dbc]``          the DBC file and signal resolutions        ``hilbench.settings``
``[log]``          the log's format and its time stamps       ``hilbench.settings``
``[runtime]``      real time: how the runners wait            ``nodekit.RuntimeConfig``
``faults``         faults on the time line                    ``hilbench.faults``
=================  =========================================  ===========================

A scenario file (TOML) is this model written down; the command-line options, the sweep's
``[base]``, the node processes' ``--scenario`` and a run's JSON ``settings`` are views of it.
Derived rules live here, in ``Scenario.resolved``: the sensors follow the ECU's period unless
set, the ECU's period is the DBC's cycle time unless set, its task runs 1 ms after the
sensors' sample (0 where the period is 1 ms or less), its level deadline follows a sensor
made slower than the DBC says, and the model check is calibrated with the run's plant.

The one story for the ECU's period: the DBC's cycle time of ``MotorVoltage`` (10 ms)
everywhere, the Python API included; the paper's 1 ms loop is the named preset ``paper``
(``PRESETS``), which ``hilbench paper`` and ``hilbench margin`` start from.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from firmware_sim import EcuConfig, TankModel, resolve_timing
from firmware_sim.safe import SAFE_SETTINGS
from nodekit.realtime import RuntimeConfig
from nodekit.settings import (
    MAX_TOML_DEPTH,
    MIN_PERIOD_S,
    SettingError,
    dump_toml,
    from_mapping,
    locate,
    nesting_depth,
    nonnegative,
    period,
    positive,
    read_toml,
    setting,
    to_mapping,
    validate,
    whole,
    with_value,
)
from plant_sim import ActuatorConfig, PumpTankParams, SensorConfig, TankConfig
from plant_sim.config import sensor_periods

from .dbc import derive_dbc, load_dbc
from .errors import BenchError, ConfigError
from .faults import Fault, parse_fault
from .wire import WireConfig

if TYPE_CHECKING:
    from cantools.database.can import Database

__all__ = [
    "INTERFACES",
    "LOG_FORMATS",
    "MAX_FRAMES",
    "MIN_PERIOD_S",
    "PRESETS",
    "RENAMED",
    "DbcConfig",
    "LogConfig",
    "RunConfig",
    "Scenario",
    "load_scenario",
    "scenario_database",
    "scenario_from_mapping",
]

#: python-can interfaces the virtual-time runtime can use. ``hilbench`` is our lean bus
#: (``hilbench.vbus``); ``virtual`` is python-can's own, kept selectable to compare.
INTERFACES = ("hilbench", "virtual")


#: ``run.max_frames``'s default: an hour at the paper's 1 ms loop (3,310 frames a second:
#: voltage, level and speed every 1 ms, three status frames every 10 ms, the setpoint
#: every 100 ms; 11.9 million, about 540 MB of candump log) passes four times over; a typo
#: in a duration (``1e308``, ``1e12``) does not.
MAX_FRAMES = 50_000_000


def _interface(value: str) -> str:
    if value not in INTERFACES:
        raise ValueError(f"must be one of {', '.join(INTERFACES)}, got {value!r}")
    return value


@dataclass(frozen=True)
class RunConfig:
    """``[run]``: how long, the step the tester applies, and the virtual-time bus."""

    duration_s: float = setting(10.0, "simulated time after the step, s", check=positive)
    step_at_s: float = setting(
        0.5, "when the tester applies the step, once the ECU runs, s", check=nonnegative
    )
    setpoint_m: float = setting(1.0, "the setpoint after the step, m")
    setpoint_before_m: float = setting(0.0, "the setpoint until the step, m")
    open_loop: bool = setting(
        False,
        "the tester asks for OPEN_LOOP (voltage = setpoint x 1 V/m: the paper's "
        "uncontrolled system) instead of AUTO",
    )
    probe_period_s: float = setting(
        0.001, "how often the plant's true level is recorded, s", check=period
    )
    interface: str = setting(
        "hilbench",
        "python-can interface for virtual time: hilbench (the lean bus) or "
        "virtual (python-can's own)",
        check=_interface,
    )
    channel: str = setting("vcan0", "the virtual-time bus's channel name")
    busy_listen_s: float = setting(
        0.3,
        "real time, node processes: before starting them, listen this long on the bus; "
        "a frame of the bench's DBC heard (another bench's nodes) refuses the run, s "
        "(not with --attach, which expects them)",
        check=positive,
    )
    stall_timeout_s: float = setting(
        1.0,
        "real time, node processes: a node none of whose frames arrived for this long "
        "(or 5 of its periods, if longer; of a node whose messages have an alive counter, "
        "none with the counter moved on and a good CRC) has stopped stepping (frozen, "
        "overloaded): "
        "the run stops and says so, exit status 3, s",
        check=positive,
    )

    external_ecu: bool = setting(
        False,
        "real time: the ECU under test is not started here but is already on the bus (a "
        "real ECU, another process); the plant and the tester run here. Its settings are "
        "its own: of [ecu], only key_file (the key it was started with) applies",
    )
    ecu_wait_s: float = setting(
        5.0,
        "real time, an ECU not started here (run.external_ecu, --attach): how long the "
        "tester waits for its first EcuStatus frame before giving up, s",
        check=positive,
    )

    max_frames: int = setting(
        MAX_FRAMES,
        "the most frames a run may send; a longer "
        "run is refused before it starts, saying its estimate (the default holds an hour "
        "at the paper's 1 ms loop: about 12 million frames, a 540 MB log)",
        check=whole(1),
    )

    def __post_init__(self) -> None:
        validate(self)


def _resolutions(value: Any) -> tuple[tuple[str, float], ...]:
    from .dbc import normalise_resolutions

    try:
        return normalise_resolutions(value)
    except BenchError as err:
        raise ValueError(str(err).removeprefix("resolutions: ")) from None


@dataclass(frozen=True)
class DbcConfig:
    """``[dbc]``: the frames' contract, and signals at another resolution."""

    file: str | None = setting(None, "the DBC file; none: the bench's dbc/pump.dbc")
    resolutions: tuple[tuple[str, float], ...] = setting(
        (),
        "signal -> new scale: the run uses a DBC derived from the file with each signal "
        "at its scale, its range kept and its length the fewest bits for it "
        "(e.g. {Level = 0.001})",
        parse=_resolutions,
        show=dict,
        keyed=True,
    )

    def __post_init__(self) -> None:
        validate(self)


#: The formats a run's log can be written in, by suffix: ``log`` is candump ``-L`` text (the
#: default), the others python-can's writers (``mf4`` needs asammdf: ``hilbench[mf4]``).
LOG_FORMATS = ("log", "asc", "blf", "csv", "mf4", "trc")


def _log_format(value: str) -> str:
    v = value.strip().lower().removeprefix(".")
    if v not in LOG_FORMATS:
        raise ValueError(f"must be one of {', '.join(LOG_FORMATS)}, got {value!r}")
    return v


def start_unix_s(text: str) -> float:
    """``log.start`` as epoch seconds (UTC): a number of seconds, or ISO 8601 (a time with no
    zone is UTC). ``ValueError`` saying what is wrong; ``now`` is the caller's to resolve."""
    import datetime as dt
    import math

    t = text.strip()
    try:
        seconds = float(t)
    except ValueError:
        try:
            when = dt.datetime.fromisoformat(t.replace("z", "Z"))
        except ValueError:
            raise ValueError(
                "must be now, epoch seconds (1765962000) or an ISO 8601 time "
                f"(2026-12-17T09:00:00Z), got {text!r}"
            ) from None
        if when.tzinfo is None:
            when = when.replace(tzinfo=dt.UTC)
        seconds = when.timestamp()
    if not math.isfinite(seconds) or seconds < 0 or seconds >= 253402300800:  # year 10000
        raise ValueError(f"must be a time from 1970 to 9999, got {text!r}")
    if seconds != math.floor(seconds):
        # A replay's clock and BLF's header start on whole seconds (milliseconds): a whole
        # second keeps every format's stamps and a replay exact.
        raise ValueError(f"must be a whole second, got {text!r}")
    return seconds


def _log_start(value: Any) -> str | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, str | int | float):
        raise ValueError(f"must be now, epoch seconds or an ISO 8601 time, got {value!r}")
    text = value if isinstance(value, str) else repr(value)
    if text.strip().lower() == "now":
        return "now"
    if text.strip().lower() == "none":
        return None
    start_unix_s(text)
    return text.strip()


@dataclass(frozen=True)
class LogConfig:
    """``[log]``: the run's log, its format and its time stamps (the run itself is the same
    whatever they are)."""

    format: str = setting(
        "log",
        "the log's format, its file's suffix: log (candump -L text), asc, blf, csv, mf4 "
        "(needs asammdf), trc",
        check=_log_format,
    )
    start: str | None = setting(
        None,
        "wall-clock stamps in virtual time: a frame at t is logged at START + t, START "
        "epoch seconds or ISO 8601 (no zone: UTC), a whole second, or now (the clock at "
        "the start of the run, to the second); none: virtual time, t from 0. Real-time "
        "logs are wall-clock already",
        parse=_log_start,
    )

    def __post_init__(self) -> None:
        validate(self)

    def path(self, folder: Path, stem: str) -> Path:
        """Where a command writes a run's log of its own naming: ``folder/stem.FORMAT``."""
        return folder / f"{stem}.{self.format}"


def _faults(value: Any) -> tuple[Fault, ...]:
    if isinstance(value, str | Fault) or not isinstance(value, tuple | list):
        raise ValueError(f"must be a list of fault specs, got {value!r}")
    out = []
    for i, item in enumerate(value):
        if isinstance(item, Fault):
            out.append(item)
        elif isinstance(item, str):
            try:
                out.append(parse_fault(item))
            except ValueError as err:
                raise ValueError(f"[{i}]: {err}") from None
        else:
            raise ValueError(f"[{i}]: expected a fault spec string, got {item!r}")
    return tuple(out)


def _fault_specs(value: tuple[Fault, ...]) -> list[str]:
    return [f.spec() for f in value]


@dataclass(frozen=True)
class Scenario:
    """A bench run: a step test of the loop. See the module docstring for the sections."""

    name: str | None = setting(
        None, 'the run\'s name in reports and file names; none: from the gains ("PID 12/15/3")'
    )
    run: RunConfig = setting(doc="run length, the step, the virtual-time bus", factory=RunConfig)
    ecu: EcuConfig = setting(doc="the pump ECU: controller, period, monitors", factory=EcuConfig)
    plant: PumpTankParams = setting(doc="the paper's motor and tank", factory=PumpTankParams)
    tank: TankConfig = setting(doc="the tank's walls", factory=TankConfig)
    actuator: ActuatorConfig = setting(doc="the pump's power stage", factory=ActuatorConfig)
    sensors: SensorConfig = setting(doc="the plant's sensors", factory=SensorConfig)
    wire: WireConfig | None = setting(
        None, "the wire model; none: frames arrive the instant they are sent"
    )
    dbc: DbcConfig = setting(doc="the DBC and its resolutions", factory=DbcConfig)
    log: LogConfig = setting(doc="the log's format and time stamps", factory=LogConfig)
    runtime: RuntimeConfig = setting(
        doc="real time: how every node's runner waits for its deadlines", factory=RuntimeConfig
    )
    faults: tuple[Fault, ...] = setting(
        (),
        'faults on the time line, as spec strings ("drop:TankLevel@1-1.5"; see '
        "hilbench.faults); in real time the gateway applies the frame faults",
        parse=_faults,
        show=_fault_specs,
    )

    def __post_init__(self) -> None:
        try:
            validate(self)
        except SettingError as err:
            raise ConfigError(str(err)) from None

    # -- derived rules ---------------------------------------------------------------------

    @property
    def label(self) -> str:
        """The name, or one made from the controller."""
        if self.name is not None:
            return self.name
        if self.run.open_loop:
            return "Open loop"
        e = self.ecu
        return f"PID {e.kp:g}/{e.ki:g}/{e.kd:g}"

    def sensor_periods_s(self) -> tuple[float | None, float | None]:
        """(level, speed) periods: as set, else the ECU's (None: the DBC's cycle times)."""
        return sensor_periods(self.sensors, self.ecu.period_s)

    def resolved(self, db: Any = None) -> Scenario:
        """This scenario with every derived rule applied and written out: the name, the
        ECU's period and phase, the sensors' periods, the ECU's sensor deadlines and its
        tank model. Resolving again changes nothing; a resolved scenario runs the same run.
        ``db``: the run's DBC (default: loaded as ``dbc`` says)."""
        if db is None:
            db = scenario_database(self)
        period_s, phase_s = resolve_timing(self.ecu, db)
        level, speed = sensor_periods(self.sensors, self.ecu.period_s)
        level = period_s if level is None else level
        speed = period_s if speed is None else speed
        m = self.ecu.monitors
        monitors = dataclasses.replace(
            m,
            level_timeout_s=_deadline(m.level_timeout_s, level, db, "TankLevel", m),
            speed_timeout_s=_deadline(m.speed_timeout_s, speed, db, "PumpSpeed", m),
        )
        ecu = dataclasses.replace(self.ecu, period_s=period_s, phase_s=phase_s, monitors=monitors)
        sensors = dataclasses.replace(self.sensors, level_period_s=level, speed_period_s=speed)
        return dataclasses.replace(self, name=self.label, ecu=ecu, sensors=sensors)

    def with_model_check(self, tolerance_m: float) -> Scenario:
        """The ECU's model check armed, calibrated with this scenario's plant (A, Rf, Kf of
        eq. (11)), a residual above ``tolerance_m`` latching FAILSAFE."""
        p = self.plant
        model = TankModel(area_m2=p.A, outlet_s_per_m2=p.Rf, kf_rad_per_m3=p.Kf)
        monitors = dataclasses.replace(
            self.ecu.monitors, tank_model=model, model_tolerance_m=tolerance_m
        )
        return dataclasses.replace(self, ecu=dataclasses.replace(self.ecu, monitors=monitors))

    # -- views -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``scenario_from_mapping`` reads it back to an equal scenario."""
        return to_mapping(self, json=True)

    def to_toml(self, *, header: str | None = None) -> str:
        """A scenario file that ``load_scenario`` reads back to an equal scenario."""
        text = dump_toml(to_mapping(self))
        return (f"# {header}\n" if header else "") + text

    def with_settings(self, settings: Iterable[tuple[str, Any]]) -> Scenario:
        """This scenario with each (dotted path, value) applied in order; values as a file
        or JSON holds them. ``ConfigError`` naming the path."""
        s = self
        for path, value in settings:
            try:
                s = with_value(s, path, value)
            except SettingError as err:
                raise ConfigError(str(err)) from None
        return s


def _deadline(
    given: float | None, period_s: float, db: Any, message: str, monitors: Any
) -> float | None:
    """An ECU deadline on a sensor frame: as ``given``; else None (the ECU's default, its
    ``timeout_cycles`` of the DBC cycle time) unless the plant sends ``message`` more slowly
    than the DBC says: then as many of the plant's periods (the ECU must not time out on a
    sensor the scenario made slow)."""
    from pump_dbc import cycle_time_s

    if given is not None:
        return given
    cycle = cycle_time_s(db.get_message_by_name(message))
    if cycle is not None and period_s <= cycle:
        return None
    return monitors.timeout_cycles * period_s


#: The flat settings of earlier versions (sweep keys, ``Bench.start`` keywords) and the
#: path each is now: what an error names when an old spelling is used.
RENAMED = {
    "kp": "ecu.kp",
    "ki": "ecu.ki",
    "kd": "ecu.kd",
    "open_loop": "run.open_loop",
    "ecu_period_s": "ecu.period_s",
    "ecu_phase_s": "ecu.phase_s",
    "level_period_s": "sensors.level_period_s",
    "speed_period_s": "sensors.speed_period_s",
    "probe_period_s": "run.probe_period_s",
    "step_at_s": "run.step_at_s",
    "setpoint_m": "run.setpoint_m",
    "setpoint_before_m": "run.setpoint_before_m",
    "duration_s": "run.duration_s",
    "derivative_on": "ecu.derivative_on",
    "derivative_filter_s": "ecu.derivative_filter_s",
    "interface": "run.interface",
    "dbc": "dbc.file",
    "supply_v": "actuator.supply_v",
    "tank_height_m": "tank.height_m",
    "level_floor": "tank.floor",
    "pump_timeout_s": "actuator.timeout_s",
    "ecu_limits_v": "ecu.limits_v",
    "fixed_point": "ecu.fixed_point",
    "level_adc_bits": "sensors.level.adc_bits",
    "level_full_scale_m": "sensors.level.full_scale_m",
    "level_noise_m": "sensors.level.noise_m",
    "noise_seed": "sensors.level.seed",
    "ecu_monitors": "ecu.monitors.enabled",
    "ecu_high_high_m": "ecu.monitors.high_high_m",
    "ecu_tank_height_m": "ecu.monitors.tank_height_m",
    "ecu_level_timeout_s": "ecu.monitors.level_timeout_s",
}
#: Named starting points. ``paper``: the paper's continuous-time loop as near as a bus
#: comes: ECU and sensors every 1 ms, the task at the sample (phase 0).
#: ``margin``: the paper's loop, 5 s after the step (a search makes dozens of runs, and the
#: criteria judge settling within 2 s). Both keep the paper's ideal controller (no output
#: limits, no tank), the one Table I was computed for.
#: ``safe``: the ECU's real-bus defaults (``firmware_sim.safe``) in virtual time: a 24 V
#: pump (``ecu.limits_v`` 0,24), a 3 m tank, high-high at 1.9 m; the settings a real-time
#: run gives every one of them left unset.
PRESETS: dict[str, tuple[tuple[str, Any], ...]] = {
    "paper": (("ecu.period_s", 0.001), ("ecu.phase_s", 0.0)),
    "margin": (("ecu.period_s", 0.001), ("ecu.phase_s", 0.0), ("run.duration_s", 5.0)),
    "safe": SAFE_SETTINGS,
}


def scenario_from_mapping(
    data: Mapping[str, Any],
    source: str = "<scenario>",
    text: str | None = None,
    base: Scenario | None = None,
) -> Scenario:
    """A scenario from a parsed TOML or JSON table; errors are one ``ConfigError`` line
    ``SOURCE[:LINE]: PATH: what is wrong`` (``text``: the file's text, to find the line)."""
    try:
        return from_mapping(Scenario, data, base=base)
    except (SettingError, ConfigError) as err:
        raise _located(err, source, text) from None


def _located(err: Exception, source: str, text: str | None) -> ConfigError:
    path = getattr(err, "path", None)
    if path is None:  # a ConfigError from a section's own check: "PATH: reason"
        path = str(err).partition(":")[0]
    line = locate(text, path) if text and path else None
    where = f"{source}:{line}" if line else source
    return ConfigError(f"{where}: {err}")


def _too_deep(path: Path) -> str:
    return f"{path}: nests objects or arrays more than {MAX_TOML_DEPTH} levels deep"


def load_scenario(path: str | Path, base: Scenario | None = None) -> Scenario:
    """Read a scenario file; ``base``: the scenario its settings apply to (default: the
    model's defaults). ``ConfigError`` naming the file, the line and the field."""
    p = Path(path)
    if p.suffix.lower() != ".json":
        try:
            data, text = read_toml(p)
        except SettingError as err:
            raise ConfigError(str(err)) from None
        return scenario_from_mapping(data, str(p), text, base)
    # A command's JSON: its settings are the scenario.
    import json

    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"{p}: cannot read: {err.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ConfigError(f"{p}: not a JSON file: {err}") from None
    except RecursionError:  # the json module parses nesting recursively
        raise ConfigError(_too_deep(p)) from None
    if nesting_depth(data) > MAX_TOML_DEPTH:
        raise ConfigError(_too_deep(p))
    if isinstance(data, dict) and isinstance(data.get("settings"), dict):
        data = data["settings"]
    return scenario_from_mapping(data, str(p), None, base)


def scenario_database(scenario: Scenario) -> Database:
    """The DBC the run uses: ``scenario.dbc`` (default ``pump.dbc``), or the variant derived
    from it with ``scenario.resolutions``. Every node and the recorder get this one."""
    if scenario.dbc.resolutions:
        return derive_dbc(scenario.dbc.resolutions, scenario.dbc.file)
    return load_dbc(scenario.dbc.file)
