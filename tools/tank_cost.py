"""What the tank's limits cost a run: ``python tools/tank_cost.py``.

The PID 12/15/3 preset (ECU and probe 1 ms, 10 s after the step) in virtual time, best of
3, without limits, with a 1.05 m top it reaches (it spills), and with a 5 m top and the
floor it never reaches (the limited path, probe by probe, with no events)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from hilbench.scenario import Scenario, run_scenario

CASES = {"no limits": {}, "top 1.05 m (spills)": {"tank_height_m": 1.05},
         "top 5 m + floor (never reached)": {"tank_height_m": 5.0, "level_floor": True}}


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for label, kw in CASES.items():
            s = Scenario(name="PID 12/15/3", kp=12, ki=15, kd=3, duration_s=10.0, **kw)
            best = float("inf")
            for _ in range(3):
                t0 = time.perf_counter()
                r = run_scenario(s, Path(tmp) / "run.log")
                best = min(best, time.perf_counter() - t0)
            print(f"{label:34s} {best:6.3f} s   spilled {r.plant['spilled_m3']:.6f} m^3 "
                  f"in {r.plant['overflow_s']:.3f} s, peak {r.level_m.max():.4f} m")


if __name__ == "__main__":
    main()
