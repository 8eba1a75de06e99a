"""How much room must high-high leave in the tank? ``python tools/tank_high_high.py``.

1. Does the ECU's trip keep a 1.2 m tank from overflowing? P 10 and PI 10/10 (the paper's
   overshooting controllers), sensors and ECU at 1 ms, 5 s after the step, with no trip and
   trips at 1.05 / 1.1 m.
2. The fault matrix's setting (``hilbench.fault_matrix.BASE``: 10 ms ECU, 0..24 V, a 3 m
   tank): for high-high from 1.6 to 2.2 m, each paper controller stepped to 0.1 m below it
   (the highest setpoint the ECU accepts, so the fastest approach), 3 s: the true peak and
   how far the level rose after the trip. The matrix's 1.9 m is read off this table.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

from hilbench.fault_matrix import BASE, CONTROLLERS, TANK_HEIGHT_M
from hilbench.scenario import Scenario, run_scenario


def small_tank(tmp: Path) -> None:
    print(f"{'run':10s} {'high-high':>9s} {'spilled m^3':>12s} {'overflow s':>10s}  ECU faults")
    for name, kp, ki in (("P 10", 10, 0), ("PI 10/10", 10, 10)):
        for hh in (None, 1.05, 1.1):
            s = Scenario(name=name).with_settings(
                [
                    ("ecu.kp", kp),
                    ("ecu.ki", ki),
                    ("ecu.kd", 0.0),
                    ("ecu.period_s", 0.001),
                    ("ecu.phase_s", 0.0),
                    ("run.duration_s", 5.0),
                    ("tank.height_m", 1.2),
                    ("ecu.monitors.high_high_m", hh),
                    ("sensors.level_period_s", 0.001),
                    ("sensors.speed_period_s", 0.001),
                ]
            )
            r = run_scenario(s, tmp / "run.log")
            print(
                f"{name:10s} {'off' if hh is None else f'{hh:g} m':>9s} "
                f"{r.plant['spilled_m3']:12.6f} {r.plant['overflow_s']:10.3f}  "
                f"{r.ecu.get('faults') or '-'}"
            )


def matrix_setting(tmp: Path) -> None:
    print(
        f"\nthe fault matrix's setting, a {TANK_HEIGHT_M:g} m tank: true peak, m "
        "(rise after the trip)"
    )
    print(f"{'high-high':>9s} " + " ".join(f"{c.name:>17s}" for c in CONTROLLERS) + "  worst")
    for hh in (1.6, 1.8, 1.9, 2.0, 2.2):
        cells, worst = [], 0.0
        for c in CONTROLLERS:
            s = Scenario(name=c.name).with_settings(
                [
                    ("ecu.kp", c.kp),
                    ("ecu.ki", c.ki),
                    ("ecu.kd", c.kd),
                    ("run.setpoint_m", round(hh - 0.1, 6)),
                    ("run.duration_s", 3.0),
                    *BASE.items(),
                    ("ecu.monitors.high_high_m", hh),
                ]
            )
            r = run_scenario(s, tmp / "run.log")
            peak = float(r.level_m.max())
            worst = max(worst, peak)
            tripped = "HIGH_HIGH" in r.ecu["faults"]
            cells.append(f"{peak:.3f} ({peak - hh:+.3f})" if tripped else f"{peak:.3f} (no trip)")
        print(
            f"{hh:8.2f}m "
            + " ".join(f"{x:>17s}" for x in cells)
            + f"  {worst:.3f}"
            + ("  OVERFLOW" if worst > TANK_HEIGHT_M else "")
        )


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        small_tank(Path(tmp))
        matrix_setting(Path(tmp))


if __name__ == "__main__":
    main()
