"""``hilbench tune``: gains that meet the criteria on the bench's own timing.

The oracle for every scenario is the bench itself, read independently of the search: the
returned gains are run through the DBC and the bus (``run_scenario``) and the plant's true
level is measured with ``step_metrics`` against the criteria written out here (settling
< 2 s, overshoot < 5 %, steady-state error < 1 %); the paper's PID 12/15/3, run the same
way, must fail there (which is what makes the scenario worth tuning). Budgets are small so
the tests stay short; where bounds are narrowed, that is the user's input to the search
(said in each), not a hint the oracle depends on.
"""

from __future__ import annotations

import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np
import pytest

from hilbench.cli import main
from hilbench.metrics import PAPER_CRITERIA, Criteria, StepMetrics, step_metrics
from hilbench.pool import worker_init
from hilbench.predict import predict, prediction_applies
from hilbench.scenario import run_scenario
from hilbench.settings import PRESETS, Scenario
from hilbench.tune import FLOOR, TuneConfig, evaluate_gains, slacks, tune, with_gains
from plant_sim import PumpTankModel

#: The paper's criteria, written out (not read from the code under test).
SETTLING_S, OVERSHOOT_PCT, SSE = 2.0, 5.0, 0.01
PAPER_GAINS = (12.0, 15.0, 3.0)


def _base(*settings):
    """The preset ``hilbench tune`` starts from (the paper's loop, 5 s after the step),
    3 s after the step here (settling is judged at 2 s), with ``settings`` on top."""
    return Scenario().with_settings([*PRESETS["margin"], ("run.duration_s", 3.0), *settings])


def _bench_figures(scenario, gains, tmp_path):
    """(settling s, overshoot %, steady-state error) of a bench run with ``gains``,
    measured from the plant's true level with ``step_metrics``."""
    run = run_scenario(with_gains(scenario, gains), tmp_path / "check.log")
    m = step_metrics(run.t, run.level_m, t_step=0.0)
    target = scenario.run.setpoint_m
    return m.settling_time_s, m.overshoot_pct, abs(target - m.steady_state) / target


def _meets(figures):
    settling, overshoot, sse = figures
    return settling < SETTLING_S and overshoot < OVERSHOOT_PCT and sse < SSE


HARD = [
    pytest.param(
        [("ecu.period_s", 0.01)],
        TuneConfig(popsize=5, maxiter=8, polish=False),
        "prediction",
        id="ecu-10ms",
    ),
    pytest.param(
        [("ecu.period_s", 0.01), ("wire.latency_s", 0.005)],
        TuneConfig(popsize=5, maxiter=8, polish=False),
        "prediction",
        id="ecu-10ms-latency-5ms",
    ),
    # Bench runs only (the linear loop would do; this exercises the bench path), a small
    # budget inside bounds the user narrowed around the 10 ms answer.
    pytest.param(
        [("ecu.period_s", 0.01), ("ecu.phase_s", 0.005)],
        TuneConfig(
            popsize=2,
            maxiter=2,
            polish=False,
            evaluate="bench",
            kp_bounds=(4, 10),
            ki_bounds=(5, 15),
            kd_bounds=(1, 2.5),
        ),
        "bench",
        id="ecu-10ms-phase-5ms-bench",
    ),
    # A 24 V pump that cannot reverse, and the ECU told so (the safe preset's limits): the
    # derivative kick is clipped, so the loop is not linear and candidates are bench runs.
    pytest.param(
        [("ecu.period_s", 0.001), ("actuator.supply_v", (0, 24)), ("ecu.limits_v", (0, 24))],
        TuneConfig(
            popsize=2,
            maxiter=1,
            polish=False,
            kp_bounds=(10, 20),
            ki_bounds=(5, 12),
            kd_bounds=(1.5, 3.5),
        ),
        "bench",
        id="ecu-1ms-supply-0-24V",
    ),
]


@pytest.mark.slow
@pytest.mark.parametrize(("settings", "config", "mode"), HARD)
def test_tuned_gains_meet_the_criteria_on_the_bench_where_the_papers_fail(
    settings, config, mode, tmp_path
):
    base = _base(*settings)
    assert not _meets(_bench_figures(base, PAPER_GAINS, tmp_path))  # the scenario is hard
    result = tune(base, config)
    assert result.mode == mode
    if mode == "bench":
        assert result.evaluations["bench"] > 0
    assert result.meets, result.best
    assert _meets(_bench_figures(base, result.best.gains, tmp_path)), result.best.gains


@pytest.mark.slow
def test_the_same_seed_gives_the_same_gains_whatever_the_workers():
    base = _base(("ecu.period_s", 0.01))
    config = TuneConfig(popsize=4, maxiter=4, polish=True, seed=7)
    first = tune(base, config)
    again = tune(base, config)
    with ProcessPoolExecutor(max_workers=2, initializer=worker_init) as pool:
        parallel = tune(base, config, executor=pool, workers=2)
    assert first.best.gains == again.best.gains == parallel.best.gains
    assert first.evaluations == parallel.evaluations
    other = tune(base, TuneConfig(popsize=4, maxiter=4, polish=True, seed=8))
    assert other.best.gains != first.best.gains  # the seed is what fixes them


@pytest.mark.slow
def test_the_prediction_and_the_bench_agree_on_the_winner(tmp_path):
    """Within the prediction's stated bounds (tests/test_predict.py: every figure within
    1 %, the overshoot within 0.2 points, the level within 1e-4 m)."""
    base = _base(("ecu.period_s", 0.01), ("wire.latency_s", 0.003))
    result = tune(base, TuneConfig(popsize=5, maxiter=6, polish=False))
    assert result.best.how == "prediction"
    winner = with_gains(base, result.best.gains)
    assert prediction_applies(winner) is None
    pred = predict(winner)
    bench = run_scenario(winner, tmp_path / "winner.log")
    assert np.max(np.abs(pred.level_m - bench.level_m)) < 1e-4
    p, b = pred.metrics, bench.bench
    assert p.overshoot_pct == pytest.approx(b.overshoot_pct, abs=0.2)
    for key in ("rise_time_s", "settling_time_s", "steady_state"):
        assert getattr(p, key) == pytest.approx(getattr(b, key), rel=0.01), key


def test_slack_is_normalised_and_a_missing_figure_fails():
    # settling 1.5 s of 2 s: 0.25; overshoot 4 % of 5 %: 0.2; error 0.2 % of 1 %: 0.8.
    m = StepMetrics(0.2, 1.5, 4.0, 0.998, 1.04, 0.5, 0.0)
    s = slacks(m, 1.0, PAPER_CRITERIA)
    assert s == pytest.approx(
        {"settling_time_s": 0.25, "overshoot_pct": 0.2, "steady_state_error": 0.8}
    )
    never = StepMetrics(0.2, math.nan, 4.0, 0.998, 1.04, 0.5, 0.0)
    assert slacks(never, 1.0, PAPER_CRITERIA)["settling_time_s"] == -math.inf

    class Missing:  # a StepMetrics whose settling does not exist (None, with a reason)
        settling_time_s = None
        overshoot_pct = 1.0
        steady_state = 1.0
        initial = 0.0

        def steady_state_error(self, target):
            return 0.0

    assert slacks(Missing(), 1.0, PAPER_CRITERIA)["settling_time_s"] == -math.inf
    tight = Criteria(settling_time_s=1.0, overshoot_pct=2.0, steady_state_error=0.001)
    assert slacks(m, 1.0, tight)["overshoot_pct"] == pytest.approx(-1.0)


def test_a_candidate_the_ecu_refuses_counts_as_failed():
    # Q8.8 holds +-128: at a 10 ms period Kd/T = 300 does not fit, so the ECU refuses it.
    base = _base(("ecu.period_s", 0.01), ("ecu.fixed_point", "Q8.8"))
    c = evaluate_gains((base, PAPER_CRITERIA, False, (1.0, 1.0, 3.0)))
    assert c.how == "refused" and "Q8.8" in (c.reason or "")
    assert not c.meets and c.objective == -FLOOR


@pytest.mark.slow
def test_a_search_that_stopped_on_the_flat_objective_now_follows_its_slope(tmp_path):
    """A 10 ms ECU behind 20 ms of wire latency, kp bounded to 20..50 (the user's input):
    every candidate of the first generation fails by far (steady-state errors of tens of
    times the 1 % limit: the loop oscillates). With failing slacks cut off at a floor they
    were all equal, and differential evolution's tol stopped after one generation (main:
    1 generation, 30 candidates, best margin -34.5). Graded, the search goes on and
    improves on its first generation. No gains in these bounds pass (the best found here
    still overshoots by 11 times the limit): the slope is what is asserted, not a pass."""
    base = _base(("ecu.period_s", 0.01), ("wire.latency_s", 0.02))
    config = TuneConfig(popsize=5, maxiter=30, polish=False, kp_bounds=(20, 50))
    result = tune(base, config)
    assert result.generations > 1
    first, last = result.history[0]["margin"], result.history[-1]["margin"]
    assert last > first  # the best got better after the first generation
    # What the bench says of the best found, measured here: it still fails, by less than
    # the first generation's best (the -34.5 of the flat search: an error of 35 %).
    settling, overshoot, sse = _bench_figures(base, result.best.gains, tmp_path)
    assert not _meets((settling, overshoot, sse))
    assert min((SSE - sse) / SSE, (OVERSHOOT_PCT - overshoot) / OVERSHOOT_PCT) > first


def test_graded_slack_keeps_the_order_however_far_it_fails():
    from hilbench.tune import graded

    # -log(1 - s) below 0: -log(2) at twice the limit's slack... by hand.
    assert graded(0.3) == 0.3 and graded(0.0) == 0.0
    assert graded(-1.0) == pytest.approx(-math.log(2))
    assert graded(-100.0) < graded(-30.0) < graded(-10.0) < graded(-1.0) < 0
    assert graded(-math.inf) == FLOOR and graded(-1e40) >= FLOOR


#: Each criterion's slack the winner keeps on the bench, at the scenario's timing and with
#: 1 ms more latency on every frame (the bench's small timing difference), at least.
ROBUST_SLACK = 0.3


@pytest.mark.slow
@pytest.mark.parametrize(("settings", "config", "mode"), HARD)
def test_the_winner_keeps_margin_on_each_criterion_with_a_little_more_latency(
    settings, config, mode, tmp_path
):
    """The winner's distance from failing on each criterion, on the bench, measured here:
    ``(limit - figure) / limit`` at the scenario's timing and with 1 ms more wire latency
    (at a task that runs at the sample, any lateness makes the ECU use a sample one period
    older). On main, the 10 ms winner (8.855/14.09/2.639) kept 0.23 of its settling and
    0.16 of its overshoot there; the full-budget 10 ms winner (8.178/11.48/1.836) went from
    0.93 % to 3.47 % overshoot with 0.5 ms."""
    base = _base(*settings)
    result = tune(base, config)
    later = 0.001 + (base.wire.latency_s if base.wire is not None else 0.0)
    for timing in (base, base.with_settings([("wire.latency_s", later)])):
        settling, overshoot, sse = _bench_figures(timing, result.best.gains, tmp_path)
        distance = {
            "settling": (SETTLING_S - settling) / SETTLING_S,
            "overshoot": (OVERSHOOT_PCT - overshoot) / OVERSHOOT_PCT,
            "steady-state error": (SSE - sse) / SSE,
        }
        assert min(distance.values()) >= ROBUST_SLACK, (result.best.gains, distance)


def _full_voltage_time_to(level_m, supply_v, duration_s=5.0):
    """When the plant, from rest, with ``supply_v`` held from t = 0 (the most any gains can
    apply), first reaches ``level_m``: the paper's motor and tank, 1 ms steps."""
    model = PumpTankModel()
    x = np.zeros(3)
    for k in range(1, round(duration_s * 1e3) + 1):
        x = model.advance(x, supply_v, 0.001)
        if x[2] >= level_m:
            return k * 1e-3
    return math.inf


def test_help_states_the_defaults(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["tune", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert "--kp-bounds" in out and "--max-overshoot" in out and "(default: 0.01)" in out


@pytest.mark.slow
def test_no_gains_meet_with_a_supply_too_small_exits_1_naming_settling(
    tmp_path, capsys, monkeypatch
):
    # A passing run ends within 1 % of 1 m and settles into 2 % of where it ends: its band
    # starts at 0.98 x 0.99 m at the lowest. With 2.03 V at most, even full voltage from the
    # step gets there only after 2 s, so no gains can settle in time (with 2.05 V it takes
    # 1.997 s, and the search finds gains that do).
    assert _full_voltage_time_to(0.98 * 0.99, 2.03) > SETTLING_S
    json_path = tmp_path / "tune.json"
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # progress goes to a terminal
    status = main(
        [
            "tune",
            "--ecu-period", "0.01",
            "--supply", "0,2.03",
            "--duration", "3",
            "--popsize", "2",
            "--maxiter", "1",
            "--no-polish",
            "--out", str(tmp_path / "out"),
            "--json", str(json_path),
        ]
    )  # fmt: skip
    captured = capsys.readouterr()
    out = captured.out
    assert status == 1, out
    assert "hilbench tune: generation 1/1: best PID" in captured.err
    assert "settling_time_s binds" in out
    data = json.loads(json_path.read_text())
    assert data["tune"]["best"]["binding"] == "settling_time_s"
    assert data["tune"]["verified"]["meets"] is False
    assert data["margins"] == []


@pytest.mark.slow
def test_the_command_verifies_the_winner_and_searches_its_margins(tmp_path, capsys):
    json_path = tmp_path / "tune.json"
    args = ["tune", "--ecu-period", "0.01", "--duration", "3", "--popsize", "4"]
    args += ["--maxiter", "4", "--out", str(tmp_path / "out"), "--json", str(json_path)]
    assert main(args) == 0
    captured = capsys.readouterr()
    out = captured.out
    assert captured.err == ""  # not a terminal: no progress lines
    data = json.loads(json_path.read_text())
    given, tuned = data["runs"]
    assert (given["kp"], given["ki"], given["kd"]) == PAPER_GAINS
    assert given["bench"]["overshoot_pct"] > OVERSHOOT_PCT  # 8.45 % at 10 ms
    assert tuned["meets_criteria"]["bench"] is True
    best = data["tune"]["best"]
    assert (tuned["kp"], tuned["ki"], tuned["kd"]) == (best["kp"], best["ki"], best["kd"])
    assert tuned["prediction"]["overshoot_pct"] == pytest.approx(
        tuned["bench"]["overshoot_pct"], abs=0.2
    )
    assert data["settings"]["ecu"]["period_s"] == 0.01
    margins = {m["parameter"]: m for m in data["margins"]}
    assert set(margins) == {"period", "latency"}
    # The winner met the criteria at 10 ms, so its period margin starts there or beyond.
    assert margins["period"]["passes"] >= 0.01
    assert margins["period"]["controller"] == tuned["name"]
    assert f"PID {best['kp']:g}/{best['ki']:g}/{best['kd']:g}" in out
