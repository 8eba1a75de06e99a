"""Does the ECU's high-high trip keep a 1.2 m tank from overflowing? ``python
tools/tank_high_high.py``: P 10 and PI 10/10 (the paper's overshooting controllers), sensors
and ECU at 1 ms, 5 s after the step, a 1.2 m tank, with no trip and trips at 1.05 / 1.1 m."""

from __future__ import annotations

import tempfile
from pathlib import Path

from hilbench.scenario import Scenario, run_scenario


def main() -> None:
    print(f"{'run':10s} {'high-high':>9s} {'spilled m^3':>12s} {'overflow s':>10s}  ECU faults")
    with tempfile.TemporaryDirectory() as tmp:
        for name, kp, ki in (("P 10", 10, 0), ("PI 10/10", 10, 10)):
            for hh in (None, 1.05, 1.1):
                s = Scenario(name=name, kp=kp, ki=ki, duration_s=5.0, tank_height_m=1.2,
                             ecu_high_high_m=hh, level_period_s=0.001, speed_period_s=0.001)
                r = run_scenario(s, Path(tmp) / "run.log")
                print(f"{name:10s} {'off' if hh is None else f'{hh:g} m':>9s} "
                      f"{r.plant['spilled_m3']:12.6f} {r.plant['overflow_s']:10.3f}  "
                      f"{r.ecu.get('faults') or '-'}")


if __name__ == "__main__":
    main()
