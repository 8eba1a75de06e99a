"""Prediction against the bench: the analytic prediction (``hilbench.predict``) beside a
virtual-time run (``hilbench.scenario.run_scenario``) of the same scenario.

    .venv/bin/python tools/predict_compare.py            # the README's three cases
    .venv/bin/python tools/predict_compare.py --grid     # and the test grid's worst points

Prints one row per case and figure, and with ``--grid`` the largest disagreement of each
figure over the grid of ``tests/test_predict.py`` (ECU periods 1/5/10/20 ms x wire latency
0/3/12/25 ms x phase 0/1 ms x the paper's controllers). Not a test: a measurement.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from hilbench.predict import predict, prediction_applies
from hilbench.scenario import Scenario, run_scenario
from hilbench.wire import WireConfig

FIGURES = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state", "peak",
           "peak_time_s")
CONTROLLERS = {"PID 12/15/3": (12, 15, 3), "PI 10/10": (10, 10, 0), "PD 10/5": (10, 0, 5),
               "PID 9/15/2": (9, 15, 2), "P 10": (10, 0, 0)}


def scenario(gains: tuple[float, float, float], period_s: float, latency_s: float = 0.0,
             phase_s: float = 0.0, duration_s: float = 5.0) -> Scenario:
    """The paper preset (sensors at the ECU period) with a pure-latency wire if any."""
    kp, ki, kd = gains
    wire = WireConfig(bitrate=None, latency_s=latency_s) if latency_s else None
    return Scenario("predict", kp=kp, ki=ki, kd=kd, ecu_period_s=period_s,
                    level_period_s=period_s, speed_period_s=period_s, ecu_phase_s=phase_s,
                    duration_s=duration_s, wire=wire)


def compare(s: Scenario, log_dir: Path) -> tuple[dict[str, float], dict[str, float]] | str:
    reason = prediction_applies(s)
    if reason is not None:
        return reason
    pred = predict(s).metrics
    bench = run_scenario(s, log_dir / "run.log").bench
    return ({k: float(getattr(pred, k)) for k in FIGURES},
            {k: float(getattr(bench, k)) for k in FIGURES})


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
    parser.add_argument("--duration", type=float, default=10.0, help="s after the step (table)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        log_dir = Path(tmp)
        cases = [("1 ms", scenario((12, 15, 3), 0.001, duration_s=args.duration)),
                 ("10 ms", scenario((12, 15, 3), 0.01, duration_s=args.duration)),
                 ("10 ms + 20 ms latency", scenario((12, 15, 3), 0.01, 0.02,
                                                    duration_s=args.duration))]
        print("PID 12/15/3, sensors at the ECU period, ECU phase 0, "
              f"{args.duration:g} s after the step")
        print(f"{'case':<24}{'figure':<17}{'prediction':>12}{'bench':>12}{'difference':>12}")
        for name, s in cases:
            got = compare(s, log_dir)
            if isinstance(got, str):
                print(f"{name:<24}not predicted: {got}")
                continue
            pred, bench = got
            for key in FIGURES:
                d = disagreement(key, pred[key], bench[key])
                unit = " pp" if key == "overshoot_pct" else " %"
                scale = 1.0 if key == "overshoot_pct" else 100.0
                print(f"{name:<24}{key:<17}{pred[key]:>12.6g}{bench[key]:>12.6g}"
                      f"{d * scale:>10.2g}{unit}")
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
                        label = (f"{cname} T={period * 1e3:g}ms L={latency * 1e3:g}ms "
                                 f"ph={phase * 1e3:g}ms")
                        got = compare(s, log_dir)
                        if isinstance(got, str):
                            skipped.append(f"{label}: {got}")
                            continue
                        points += 1
                        pred, bench = got
                        for key in FIGURES:
                            d = disagreement(key, pred[key], bench[key])
                            if d > worst[key][0]:
                                worst[key] = (d, f"{label} (prediction {pred[key]:.6g}, "
                                                 f"bench {bench[key]:.6g})")
        print(f"\ngrid: {points} points compared, {len(skipped)} not predicted, "
              f"{time.perf_counter() - start:.1f} s wall")
        for key, (d, where) in worst.items():
            shown = f"{d:.3g} pp" if key == "overshoot_pct" else f"{d * 100:.3g} %"
            print(f"  largest {key} disagreement {shown}: {where}")
        for line in skipped:
            print(f"  not predicted: {line}")


if __name__ == "__main__":
    main()
