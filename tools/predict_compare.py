"""Prediction against the bench: the analytic prediction (``hilbench.predict``) beside a
virtual-time run (``hilbench.scenario.run_scenario``) of the same scenario.

    .venv/bin/python tools/predict_compare.py            # the docs' worked cases
    .venv/bin/python tools/predict_compare.py --grid     # and the grid's worst points

The cases are command lines, parsed by ``hilbench``'s own parser into the scenario that
command runs (PID 12/15/3): ``hilbench paper`` at 1 ms and 10 ms, with and without a 20 ms
latency, and ``hilbench run --duration 5`` (ECU task 1 ms after the sample) with and
without it. Prints one row per case and figure, and with ``--grid`` the largest
disagreement of each figure over a grid like ``tests/test_predict.py``'s (ECU periods
1/5/10/20 ms x wire latency 0/3/12/25 ms x phase 0/1 ms x all five paper controllers,
6 s after the step). Not a test: a measurement.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from hilbench.cli import build_parser
from hilbench.commands.options import scenario_from_args
from hilbench.paper import paper_scenarios
from hilbench.predict import predict, prediction_applies
from hilbench.scenario import Scenario, run_scenario
from hilbench.wire import WireConfig

#: The docs' worked cases, as the commands that run them.
CASES = (
    "hilbench paper",
    "hilbench paper --ecu-period 0.01",
    "hilbench paper --ecu-period 0.01 --latency 0.02",
    "hilbench run --duration 5",
    "hilbench run --duration 5 --latency 0.02",
)

FIGURES = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state", "peak", "peak_time_s")
CONTROLLERS = {
    "PID 12/15/3": (12, 15, 3),
    "PI 10/10": (10, 10, 0),
    "PD 10/5": (10, 0, 5),
    "PID 9/15/2": (9, 15, 2),
    "P 10": (10, 0, 0),
}


def scenario(
    gains: tuple[float, float, float],
    period_s: float,
    latency_s: float = 0.0,
    phase_s: float = 0.0,
    duration_s: float = 5.0,
) -> Scenario:
    """The paper preset (sensors at the ECU period) with a pure-latency wire if any."""
    kp, ki, kd = gains
    wire = WireConfig(bitrate=None, latency_s=latency_s) if latency_s else None
    return Scenario(name="predict", wire=wire).with_settings(
        [
            ("ecu.kp", kp),
            ("ecu.ki", ki),
            ("ecu.kd", kd),
            ("ecu.period_s", period_s),
            ("ecu.phase_s", phase_s),
            ("sensors.level_period_s", period_s),
            ("sensors.speed_period_s", period_s),
            ("run.duration_s", duration_s),
        ]
    )


def command_scenario(line: str) -> Scenario:
    """The PID 12/15/3 scenario that ``line`` (a ``hilbench`` command line) runs."""
    args = build_parser().parse_args(line.split()[1:])
    if args.command == "run":
        return scenario_from_args(args)
    base = scenario_from_args(args, preset="paper")
    (pid,) = [s for s in paper_scenarios(base) if s.name == "PID 12/15/3"]
    return pid


def compare(s: Scenario, log_dir: Path) -> tuple[dict[str, float], dict[str, float]] | str:
    reason = prediction_applies(s)
    if reason is not None:
        return reason
    pred = predict(s).metrics
    bench = run_scenario(s, log_dir / "run.log").bench
    return (
        {k: float(getattr(pred, k)) for k in FIGURES},
        {k: float(getattr(bench, k)) for k in FIGURES},
    )


def disagreement(key: str, p: float, b: float) -> float:
    """Overshoot: points; the others: relative."""
    if math.isnan(p) and math.isnan(b):
        return 0.0
    if key == "overshoot_pct":
        return abs(p - b)
    return abs(p - b) / abs(b) if b else abs(p - b)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--grid", action="store_true", help="also the test grid's worst points")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = Path(tmp)
        for line in CASES:
            s = command_scenario(line)
            got = compare(s, log_dir)
            print(
                f"\n{line}  (PID 12/15/3; delay {predict(s).delay_s * 1e3:g} ms)"
                if not isinstance(got, str)
                else f"\n{line}"
            )
            if isinstance(got, str):
                print(f"  not predicted: {got}")
                continue
            print(f"  {'figure':<17}{'prediction':>12}{'bench':>12}{'difference':>14}")
            pred, bench = got
            for key in FIGURES:
                d = disagreement(key, pred[key], bench[key])
                shown = f"{d:.2g} pp" if key == "overshoot_pct" else f"{d * 100:.2g} %"
                print(f"  {key:<17}{pred[key]:>12.6g}{bench[key]:>12.6g}{shown:>14}")
        if not args.grid:
            return
        worst: dict[str, tuple[float, str]] = dict.fromkeys(FIGURES, (0.0, ""))
        skipped: list[str] = []
        points = 0
        start = time.perf_counter()
        for cname, gains in CONTROLLERS.items():
            for period in (0.001, 0.005, 0.01, 0.02):
                for latency in (0.0, 0.003, 0.012, 0.025):
                    for phase in (0.0, 0.001):
                        phase = min(phase, period / 2)
                        s = scenario(gains, period, latency, phase, duration_s=6.0)
                        label = (
                            f"{cname} T={period * 1e3:g}ms L={latency * 1e3:g}ms "
                            f"ph={phase * 1e3:g}ms"
                        )
                        got = compare(s, log_dir)
                        if isinstance(got, str):
                            skipped.append(f"{label}: {got}")
                            continue
                        points += 1
                        pred, bench = got
                        for key in FIGURES:
                            d = disagreement(key, pred[key], bench[key])
                            if d > worst[key][0]:
                                worst[key] = (
                                    d,
                                    f"{label} (prediction {pred[key]:.6g}, bench {bench[key]:.6g})",
                                )
        print(
            f"\ngrid: {points} points compared, {len(skipped)} not predicted, "
            f"{time.perf_counter() - start:.1f} s wall"
        )
        for key, (d, where) in worst.items():
            shown = f"{d:.3g} pp" if key == "overshoot_pct" else f"{d * 100:.3g} %"
            print(f"  largest {key} disagreement {shown}: {where}")
        for line in skipped:
            print(f"  not predicted: {line}")


if __name__ == "__main__":
    main()
