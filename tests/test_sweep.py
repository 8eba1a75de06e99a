"""``hilbench sweep``: the file format, ``apply_setting``, and sweeps through the CLI and
through any executor. The oracles: Scenarios and figures written out by hand, the paper's
criteria as numbers (2 s, 5 %, 1 %), ``hilbench run`` and ``run_scenario`` for "a sweep
changes nothing", and the csv/json modules for what is on disk."""

from __future__ import annotations

import csv
import json
from concurrent.futures import Executor, Future, ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import pytest

from conftest import run_json
from firmware_sim import EcuConfig
from hilbench.cli import main
from hilbench.errors import ConfigError
from hilbench.metrics import StepMetrics
from hilbench.scenario import Scenario, run_scenario
from hilbench.settings import DbcConfig, RunConfig
from hilbench.sweep import (
    apply_setting,
    build_scenario,
    load_sweep,
    read_csv_rows,
    run_sweep,
)
from hilbench.wire import WireConfig
from plant_sim import ActuatorConfig, PumpTankParams, SensorConfig

PNG = b"\x89PNG\r\n\x1a\n"

SMALL = """
[base]
run.duration_s = 1.5

[[controller]]
name = "PID 12/15/3"
ecu.kp = 12
ecu.ki = 15
ecu.kd = 3

[[controller]]
name = "PD 10/5"
ecu.kp = 10
ecu.kd = 5

[grid]
"ecu.period_s" = [0.002, 0.005, 0.01]
"""


def write(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def comparable(rows: list[dict]) -> list[dict]:
    """Rows in run order without the wall time (the one column a rerun changes)."""
    return sorted(
        ({k: v for k, v in r.items() if k != "wall_s"} for r in rows), key=lambda r: r["run"]
    )


# -- the file -----------------------------------------------------------------------------

BAD_FILES = [
    ("[foo]\nx = 1", "[foo]: unknown table"),
    (
        "[base]\necu.perod_s = 0.01",
        "[base] ecu.perod_s: unknown setting 'ecu.perod_s' (did you mean 'ecu.period_s'?)",
    ),
    # The flat keys of earlier sweep files: one line naming the new path.
    (
        "[base]\necu_period_s = 0.01",
        "[base] ecu_period_s: 'ecu_period_s' is now 'ecu.period_s' (a path in the settings model)",
    ),
    (
        "[base]\nresolution.Level = 0.01",
        "[base] resolution.Level: 'resolution.Level' is now 'dbc.resolutions.Level'",
    ),
    ('[base]\nrun.duration_s = "long"', "[base] run.duration_s: expected a number, got 'long'"),
    ("[base]\necu.kp = true", "[base] ecu.kp: expected a number, got True"),
    ("[base]\nrun.open_loop = 1", "[base] run.open_loop: expected true or false, got 1"),
    ("[base]\nrun.duration_s = -1", "[base] run.duration_s: must be a finite number > 0"),
    (
        '[base]\nsensors.level_period_s = "dbc"',
        "[base] sensors.level_period_s: expected a number or \"none\", got 'dbc'",
    ),
    (
        '[base]\necu.derivative_on = "output"',
        "[base] ecu.derivative_on: expected 'error' or 'measurement'",
    ),
    ('[base]\nname = "x"', "[base] name: name is a controller's"),
    ('[base]\nrun.channel = "can1"', "[base] run.channel: each run of a sweep has a virtual-time"),
    ("[base]\nwire = 1", '[base] wire: expected a table or "none", got 1'),
    ("[base]\nwire.bitrat = 500000", "[base] wire.bitrat: unknown setting 'wire.bitrat'"),
    ("[base.wire]\nloss = 1.5", "[base] wire.loss: must be a probability in [0, 1)"),
    ("[base]\nplant.A = 0", "[base] plant.A: must be a finite number > 0"),
    ("[base]\nplant.Q = 1", "[base] plant.Q: unknown setting 'plant.Q'"),
    ('[base]\nfaults = ["drop:Nope@1-2"]', "[base] faults: drop:Nope@1.0-2.0: no message 'Nope'"),
    (
        '[base]\nfaults = ["silence:pump@1-2"]',
        "[base] faults: silence:pump@1.0-2.0: no node 'pump'",
    ),
    ('[base]\nfaults = ["dropp:TankLevel"]', "[base] faults: [0]: unknown fault kind 'dropp'"),
    (
        "[base]\ndbc.resolutions = 1",
        "[base] dbc.resolutions: set it signal by signal: dbc.resolutions.<signal>",
    ),
    ('[base]\ndbc.resolutions.Level = "fine"', "[base] dbc.resolutions.Level: expected a number"),
    ("[base]\ndbc.resolutions.Level = -1", "[base] dbc.resolutions.Level: "),
    ("[grid]\ndbc.resolutions.Levl = [0.001]", "[grid] dbc.resolutions.Levl: "),
    ("[base]\necu.period = 1", "[base] ecu.period: unknown setting 'ecu.period'"),
    ('[grid]\n"ecu.period_s" = 0.01', "[grid] ecu.period_s: expected a non-empty list of values"),
    ('[grid]\n"ecu.period_s" = []', "[grid] ecu.period_s: expected a non-empty list of values"),
    (
        '[grid]\n"ecu.period_s" = [0.01, 0.01]',
        "[grid] ecu.period_s: the value 0.01 is listed twice",
    ),
    ('[grid]\n"ecu.period_s" = [0.01, "fast"]', "[grid] ecu.period_s: expected a number or"),
    ('[grid]\n"wire.bitrate" = [500000, 123]', "[grid] wire.bitrate: must be one of"),
    (
        '[grid]\n"ecu.kp" = [1, 2]',
        "[grid] ecu.kp: the default controllers (the paper's) set their gains",
    ),
    ('[[controller]]\necu.kp = "x"', "[controller 1] ecu.kp: expected a number, got 'x'"),
    ("[[controller]]\nname = 3", "[controller 1] name: expected a string, got 3"),
    (
        '[[controller]]\necu.kp = 1\n[grid]\n"ecu.kp" = [1, 2]',
        "[controller 1] ecu.kp: is also swept in [grid]",
    ),
    (
        '[[controller]]\nname = "a"\n[[controller]]\nname = "a"',
        "[controller 2] name: 'a' names two controllers",
    ),
    ("controller = 3", "[controller]: must be [[controller]] tables"),
    ("base = 3", "[base]: must be a table"),
    ("[base\nx = 1", "not a TOML file"),
]


@pytest.mark.parametrize("text,says", BAD_FILES)
def test_every_bad_file_is_one_line_naming_file_table_and_key(text, says, tmp_path, capsys):
    path = write(tmp_path, text, "bad.toml")
    with pytest.raises(ConfigError) as err:
        load_sweep(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and says in message, message
    assert "\n" not in message
    # Through the CLI: exit 2, one line, no traceback, nothing run.
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and says in lines[0]
    assert not (tmp_path / "out").exists()


def test_a_missing_file_is_one_line(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.toml"), "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    missing = f"{tmp_path / 'none.toml'}: cannot read: No such file or directory"
    assert err == [f"hilbench sweep: error: {missing}"]


def test_file_defaults_and_both_spellings_of_nested_keys(tmp_path):
    spec = load_sweep(
        write(
            tmp_path,
            """
[base]
wire.bitrate = 250000
[base.plant]
A = 0.25
[grid]
"wire.latency_s" = [0, 0.001]
plant.Rf = [0.5, 1]
""",
        )
    )
    assert spec.base == (("wire.bitrate", 250000), ("plant.A", 0.25))
    assert spec.grid == (("wire.latency_s", (0.0, 0.001)), ("plant.Rf", (0.5, 1.0)))

    def gains(kp, ki, kd):
        return {"ecu.kp": kp, "ecu.ki": ki, "ecu.kd": kd}

    # No [[controller]]: the paper's five closed loops, in Table I's order.
    assert [(c.name, dict(c.settings)) for c in spec.controllers] == [
        ("P 10", gains(10, 0, 0)),
        ("PI 10/10", gains(10, 10, 0)),
        ("PD 10/5", gains(10, 0, 5)),
        ("PID 12/15/3", gains(12, 15, 3)),
        ("PID 9/15/2", gains(9, 15, 2)),
    ]
    assert spec.total == 5 * 2 * 2
    # A controller table's gains default to 0 and its name to hilbench run's "PID kp/ki/kd".
    spec = load_sweep(
        write(tmp_path, '[[controller]]\necu.kp = 7\necu.derivative_on = "measurement"')
    )
    assert [(c.name, dict(c.settings)) for c in spec.controllers] == [
        (
            "PID 7/0/0",
            {"ecu.kp": 7, "ecu.derivative_on": "measurement", "ecu.ki": 0.0, "ecu.kd": 0.0},
        )
    ]
    assert spec.total == 1


# -- apply_setting ------------------------------------------------------------------------

S = Scenario(name="s")


@pytest.mark.parametrize(
    "key,value,expected",
    [
        # a TOML integer for a float field
        ("ecu.kp", 3, Scenario(name="s", ecu=EcuConfig(kp=3.0))),
        ("run.duration_s", 2.5, Scenario(name="s", run=RunConfig(duration_s=2.5))),
        ("run.open_loop", True, Scenario(name="s", run=RunConfig(open_loop=True))),
        (
            "ecu.derivative_on",
            "measurement",
            Scenario(name="s", ecu=EcuConfig(derivative_on="measurement")),
        ),
        (
            "sensors.level_period_s",
            "none",
            Scenario(name="s", sensors=SensorConfig(level_period_s=None)),
        ),
        ("ecu.period_s", 0.02, Scenario(name="s", ecu=EcuConfig(period_s=0.02))),
        (
            "dbc.file",
            "dbc/variants/level_12bit.dbc",
            Scenario(name="s", dbc=DbcConfig(file="dbc/variants/level_12bit.dbc")),
        ),
        # A wire created where there was none has no frame time, as `hilbench run --latency`.
        (
            "wire.latency_s",
            0.002,
            Scenario(name="s", wire=WireConfig(bitrate=None, latency_s=0.002)),
        ),
        ("wire.bitrate", 125000, Scenario(name="s", wire=WireConfig(bitrate=125000))),
        ("wire.stuffing", False, Scenario(name="s", wire=WireConfig(bitrate=None, stuffing=False))),
        ("plant.Kf", 2, Scenario(name="s", plant=PumpTankParams(Kf=2.0))),
        # A signal's scale on the bus: the run derives a DBC (hilbench.dbc.derive_dbc).
        (
            "dbc.resolutions.Level",
            0.005,
            Scenario(name="s", dbc=DbcConfig(resolutions=(("Level", 0.005),))),
        ),
        # Faults as --fault writes them (hilbench.faults' grammar).
        ("faults", ["drop:TankLevel@1-1.5"], Scenario(name="s", faults=("drop:TankLevel@1-1.5",))),
    ],
)
def test_apply_setting_each_kind_of_key(key, value, expected):
    got = apply_setting(S, key, value)
    assert got == expected
    assert type(got.ecu.kp) is float


def test_apply_setting_changes_only_its_field_of_an_existing_wire_and_plant():
    s = Scenario(
        name="s",
        wire=WireConfig(bitrate=250000, jitter_s=0.001, seed=4),
        plant=PumpTankParams(A=0.25),
    )
    assert apply_setting(s, "wire.loss", 0.1).wire == WireConfig(
        bitrate=250000, jitter_s=0.001, seed=4, loss=0.1
    )
    assert apply_setting(s, "plant.R", 2).plant == PumpTankParams(A=0.25, R=2.0)


@pytest.mark.parametrize(
    "key,value,says",
    [
        ("ecu.kpp", 1, "unknown setting 'ecu.kpp' (did you mean 'ecu.kp'?)"),
        ("kp", 1, "'kp' is now 'ecu.kp'"),
        ("wire.foo", 1, "unknown setting 'wire.foo'"),
        ("other.x", 1, "unknown setting 'other.x'"),
        ("ecu.kp", "1", "ecu.kp: expected a number, got '1'"),
        ("wire.seed", 1.5, "wire.seed: expected a whole number, got 1.5"),
        ("wire.bitrate", True, 'wire.bitrate: expected a whole number or "none", got True'),
    ],
)
def test_apply_setting_errors_name_the_key(key, value, says):
    with pytest.raises(ConfigError, match=None) as err:
        apply_setting(S, key, value)
    assert says in str(err.value)


def test_tuple_fields_take_toml_lists():
    """The tuple fields (actuator.supply_v, ecu.limits_v, dbc.resolutions) from TOML lists."""
    pair = apply_setting(S, "actuator.supply_v", [0, 24])
    assert pair.actuator == ActuatorConfig(supply_v=(0.0, 24.0))
    assert apply_setting(pair, "actuator.supply_v", "none").actuator.supply_v is None
    assert apply_setting(S, "ecu.limits_v", [-10, 10]).ecu == EcuConfig(limits_v=(-10.0, 10.0))
    table = apply_setting(S, "dbc.resolutions", [["Level", 0.01], ["Speed", 1]])
    assert table.dbc == DbcConfig(resolutions=(("Level", 0.01), ("Speed", 1.0)))
    for bad in ([0, 24, 1], [0, "x"], 24):
        with pytest.raises(ConfigError, match="actuator.supply_v: "):
            apply_setting(S, "actuator.supply_v", bad)


def test_sensors_follow_the_ecu_period_unless_set():
    base = Scenario(name="b", ecu=EcuConfig(period_s=0.01))

    def periods(s):
        r = s.resolved()
        return r.ecu.period_s, r.sensors.level_period_s, r.sensors.speed_period_s

    assert periods(base) == (0.01, 0.01, 0.01)
    assert periods(build_scenario(base, "x", {"ecu.period_s": 0.005})) == (0.005, 0.005, 0.005)
    assert periods(
        build_scenario(base, "x", {"ecu.period_s": 0.005, "sensors.level_period_s": 0.02})
    ) == (0.005, 0.02, 0.005)


# -- sweeps -------------------------------------------------------------------------------

CRITERIA = {"settling_time_s": 2.0, "overshoot_pct": 5.0, "steady_state_error": 0.01}


@pytest.mark.slow
def test_small_sweep_through_the_cli(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["sweep", str(write(tmp_path, SMALL)), "--out", str(out), "--jobs", "1"]) == 0
    stdout = capsys.readouterr()
    assert stdout.err == ""  # no progress bar when stderr is not a terminal
    assert "6 runs (2 controllers x 3 settings), 1 worker" in stdout.out
    rows = jsonl(out / "sweep.jsonl")
    assert sorted(r["run"] for r in rows) == list(range(6))
    assert list(rows[0]) == [
        "run",
        "controller",
        "kp",
        "ki",
        "kd",
        "ecu.period_s",
        "status",
        "rise_time_s",
        "settling_time_s",
        "overshoot_pct",
        "steady_state",
        "steady_state_error",
        "undefined",
        "meets_criteria",
        "failed",
        "bus_load",
        "frames_lost",
        "wall_s",
        "pred_rise_time_s",
        "pred_settling_time_s",
        "pred_overshoot_pct",
        "pred_steady_state",
        "pred_steady_state_error",
        "pred_undefined",
        "pred_meets_criteria",
        "error",
    ]
    assert [(r["controller"], r["ecu.period_s"]) for r in rows] == [
        (c, p) for p in (0.002, 0.005, 0.01) for c in ("PID 12/15/3", "PD 10/5")
    ]
    for r in rows:
        assert r["status"] == "ok" and r["error"] is None and r["wall_s"] > 0
        assert r["bus_load"] is None and r["frames_lost"] is None  # no wire
        # The command wires in hilbench.predict: linear here, so the prediction agrees
        # with the bench within the bounds (its own tests check it more closely).
        assert abs(r["pred_overshoot_pct"] - r["overshoot_pct"]) < 0.2
        assert r["pred_meets_criteria"] == r["meets_criteria"]
        # The verdict is the paper's criteria of the row's own figures (target 1 m from 0).
        sse = abs(1.0 - r["steady_state"])
        assert r["steady_state_error"] == pytest.approx(sse, rel=1e-12)
        met = {
            "settling_time_s": r["settling_time_s"] is not None and r["settling_time_s"] < 2,
            "overshoot_pct": r["overshoot_pct"] < 5,
            "steady_state_error": sse < 0.01,
        }
        assert r["meets_criteria"] == all(met.values())
        assert r["failed"] == " ".join(k for k, ok in met.items() if not ok)
    # PD 10/5 misses the steady state (type-0 loop: 0.832 in Table I) whatever the period.
    assert all("steady_state_error" in r["failed"] for r in rows if r["controller"] == "PD 10/5")

    # The CSV says what the JSONL says, cell by cell (read with the csv module alone) ...
    with open(out / "sweep.csv", newline="") as f:
        cells = list(csv.DictReader(f))
    by_run = {r["run"]: r for r in rows}
    assert len(cells) == 6
    for cell in cells:
        row = by_run[int(cell["run"])]
        assert list(cell) == list(row)
        for k, v in row.items():
            if v is None:
                assert cell[k] == ""
            elif isinstance(v, bool):
                assert cell[k] == ("true" if v else "false")
            elif isinstance(v, str):
                assert cell[k] == v
            else:
                assert float(cell[k]) == v
    # ... and reads back typed, as the JSONL has it.
    assert comparable(
        list(read_csv_rows(out / "sweep.csv", load_sweep(tmp_path / "sweep.toml")))
    ) == comparable(rows)

    summary = json.loads((out / "sweep.json").read_text())
    assert summary["summary"]["runs"] == 6 and summary["summary"]["errors"] == 0
    assert summary["criteria"] == CRITERIA
    # settings: the scenario every run starts from ([base] on the model), written out whole
    assert summary["settings"]["run"]["duration_s"] == 1.5
    assert summary["settings"]["ecu"]["period_s"] == 0.01  # the DBC's, resolved
    assert summary["sweep"]["grid"] == {"ecu.period_s": [0.002, 0.005, 0.01]}
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == ["sweep-ecu.period-s.png"]  # one swept setting: no pass/fail map
    assert (out / pngs[0]).read_bytes().startswith(PNG)
    assert not (out / "runs").exists()  # logs are not kept by default

    # A sweep row is the run `hilbench run` does with the same settings ...
    assert (
        main(["run", "--ecu-period", "0.005", "--duration", "1.5", "--out", str(tmp_path / "run")])
        == 0
    )
    one = run_json(tmp_path / "run" / "run.json")
    row = next(r for r in rows if r["controller"] == "PID 12/15/3" and r["ecu.period_s"] == 0.005)
    assert {k: row[k] for k in one["bench"]} == one["bench"]
    # ... and the one run_scenario does with that Scenario written out by hand.
    pd = run_scenario(
        Scenario(
            name="PD",
            ecu=EcuConfig(kp=10, ki=0, kd=5, period_s=0.002, phase_s=0.001),
            sensors=SensorConfig(level_period_s=0.002, speed_period_s=0.002),
            run=RunConfig(duration_s=1.5),
        ),
        tmp_path / "pd.log",
    )
    row = next(r for r in rows if r["controller"] == "PD 10/5" and r["ecu.period_s"] == 0.002)
    assert {k: row[k] for k in pd.bench.figures()} == pd.bench.figures()


TWO_BY_TWO = """
[base]
run.duration_s = 0.6
[[controller]]
name = "PID"
ecu.kp = 12
ecu.ki = 15
ecu.kd = 3
[[controller]]
name = "P"
ecu.kp = 10
[grid]
"ecu.period_s" = [0.005, 0.01]
"wire.latency_s" = [0.0, 0.002]
"""


class SyncExecutor(Executor):
    """The least an Executor can be: runs each job when it is submitted."""

    def submit(self, fn, /, *args, **kwargs):
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as err:
            future.set_exception(err)
        return future


@pytest.mark.slow
def test_any_executor_gives_the_same_rows(tmp_path):
    spec = load_sweep(write(tmp_path, TWO_BY_TWO))
    results = {}
    with ThreadPoolExecutor(2) as threads, ProcessPoolExecutor(2) as procs:
        for name, ex in (
            ("none", None),
            ("sync", SyncExecutor()),
            ("threads", threads),
            ("processes", procs),
        ):
            summary = run_sweep(spec, tmp_path / name, executor=ex, plot=False)
            assert summary.runs == 8 and summary.errors == 0
            results[name] = comparable(jsonl(tmp_path / name / "sweep.jsonl"))
    assert results["sync"] == results["none"]
    assert results["threads"] == results["none"]
    assert results["processes"] == results["none"]
    # The wire is on (a pure latency): bus load and lost frames are filled in.
    assert all(r["bus_load"] == 0.0 and r["frames_lost"] == 0 for r in results["none"])


@pytest.mark.slow
def test_two_swept_settings_give_a_pass_fail_map_and_kept_logs_are_the_runs_logs(tmp_path):
    spec = load_sweep(write(tmp_path, TWO_BY_TWO))
    summary = run_sweep(spec, tmp_path / "out", logs=True)
    assert sorted(p.name for p in summary.plots) == [
        "sweep-ecu.period-s.png",
        "sweep-passfail-ecu.period-s-wire.latency-s.png",
        "sweep-wire.latency-s.png",
    ]
    for p in summary.plots:
        assert p.stat().st_size > 1000 and p.read_bytes().startswith(PNG)
    logs = sorted((tmp_path / "out" / "runs").iterdir())
    assert [p.name for p in logs][:2] == ["000000-pid.log", "000001-p.log"]
    # Run 3: the P controller at 5 ms with a 2 ms latency (the last key varies fastest).
    again = run_scenario(
        Scenario(
            name="P",
            ecu=EcuConfig(kp=10, ki=0, kd=0, period_s=0.005, phase_s=0.001),
            sensors=SensorConfig(level_period_s=0.005, speed_period_s=0.005),
            run=RunConfig(duration_s=0.6),
            wire=WireConfig(bitrate=None, latency_s=0.002),
        ),
        tmp_path / "again.log",
    )
    assert logs[3].name == "000003-p.log"
    assert logs[3].read_bytes() == again.log.read_bytes()
    row = next(r for r in jsonl(tmp_path / "out" / "sweep.jsonl") if r["run"] == 3)
    assert row["bus_load"] == 0.0  # a pure latency: no frame time, no load
    assert {k: row[k] for k in again.bench.figures()} == again.bench.figures()
    # Keeping the logs changes no row.
    run_sweep(spec, tmp_path / "nologs", plot=False)
    assert not (tmp_path / "nologs" / "runs").exists()
    assert comparable(jsonl(tmp_path / "nologs" / "sweep.jsonl")) == comparable(
        jsonl(tmp_path / "out" / "sweep.jsonl")
    )


@pytest.mark.slow
def test_a_run_that_raises_is_a_row(tmp_path):
    # The ECU's task 3 ms into its period: fine at 5 ms, impossible at 2 ms.
    spec = load_sweep(
        write(
            tmp_path,
            """
[base]
run.duration_s = 0.5
ecu.phase_s = 0.003
[[controller]]
ecu.kp = 10
[grid]
"ecu.period_s" = [0.002, 0.005]
""",
        )
    )
    summary = run_sweep(spec, tmp_path / "out")
    assert (summary.runs, summary.errors, summary.passed) == (2, 1, {"PID 10/0/0": 0})
    bad, good = sorted(jsonl(tmp_path / "out" / "sweep.jsonl"), key=lambda r: r["run"])
    assert bad["status"] == "error" and bad["ecu.period_s"] == 0.002
    assert bad["error"].startswith("ConfigError: ecu.phase_s: must be less than the period")
    assert bad["rise_time_s"] is None and bad["meets_criteria"] is None
    assert good["status"] == "ok" and good["error"] is None and good["rise_time_s"] > 0
    with open(tmp_path / "out" / "sweep.csv", newline="") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["error", "ok"]


GUESS = StepMetrics(
    rise_time_s=0.2,
    settling_time_s=1.5,
    overshoot_pct=4.0,
    steady_state=0.995,
    peak=1.04,
    peak_time_s=0.4,
    initial=0.0,
)


def fixed_predictor(scenario: Scenario) -> StepMetrics | None:
    """A stand-in for hilbench.predict: a prediction at 5 ms only."""
    return GUESS if scenario.ecu.period_s == 0.005 else None


def test_a_predictors_values_land_in_the_prediction_columns(tmp_path):
    spec = load_sweep(write(tmp_path, TWO_BY_TWO))
    with ProcessPoolExecutor(2) as procs:  # the predictor goes to the workers
        run_sweep(spec, tmp_path / "out", executor=procs, predictor=fixed_predictor, plot=False)
    rows = jsonl(tmp_path / "out" / "sweep.jsonl")
    for r in rows:
        if r["ecu.period_s"] == 0.005:
            assert (
                r["pred_rise_time_s"],
                r["pred_settling_time_s"],
                r["pred_overshoot_pct"],
                r["pred_steady_state"],
            ) == (0.2, 1.5, 4.0, 0.995)
            assert r["pred_steady_state_error"] == pytest.approx(0.005)
            assert r["pred_meets_criteria"] is True  # 1.5 < 2, 4 < 5, 0.5 % < 1 %
        else:
            assert all(r[k] is None for k in r if k.startswith("pred_"))


def test_progress_bar_draws_to_its_stream():
    import io

    from hilbench.commands.sweep import ProgressBar

    s = io.StringIO()
    bar = ProgressBar(s, width=10)
    bar(5, 10)
    bar(10, 10)
    text = s.getvalue()
    assert text.endswith("\n") and "[##########] 10/10" in text


@pytest.mark.slow
def test_dask_client_executor(tmp_path):
    distributed = pytest.importorskip("distributed")
    spec = load_sweep(write(tmp_path, TWO_BY_TWO))
    run_sweep(spec, tmp_path / "sync", plot=False)
    with (
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        run_sweep(spec, tmp_path / "dask", executor=client.get_executor(), plot=False)
    assert comparable(jsonl(tmp_path / "dask" / "sweep.jsonl")) == comparable(
        jsonl(tmp_path / "sync" / "sweep.jsonl")
    )


def test_nan_figures_are_empty_cells(tmp_path):
    """A step of 0 m has no rise, settling or overshoot (NaN): null in JSONL, empty in CSV."""
    text = "[base]\nrun.duration_s = 0.2\nrun.setpoint_m = 0.0\n[[controller]]\necu.kp = 10\n"
    spec = load_sweep(write(tmp_path, text))
    run_sweep(spec, tmp_path / "out", plot=False)
    (row,) = jsonl(tmp_path / "out" / "sweep.jsonl")
    assert row["settling_time_s"] is None and row["meets_criteria"] is False
    assert "settling_time_s" in row["failed"]
    with open(tmp_path / "out" / "sweep.csv", newline="") as f:
        assert next(csv.DictReader(f))["settling_time_s"] == ""


def _blas_threads() -> list[int]:
    from threadpoolctl import threadpool_info

    return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]


def test_pool_workers_run_blas_in_one_thread():
    """OpenBLAS's idle threads spin and take the other core from the other worker."""
    pytest.importorskip("threadpoolctl")
    from hilbench.pool import worker_init

    with ProcessPoolExecutor(1, initializer=worker_init) as pool:
        threads = pool.submit(_blas_threads).result()
    assert threads and set(threads) == {1}
