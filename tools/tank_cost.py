"""What the tank's limits cost a run: ``python tools/tank_cost.py``.

The PID 12/15/3 preset (ECU and probe 1 ms, 10 s after the step) in virtual time, best of
3, without limits, with a 1.05 m top it reaches (it spills), and with a 5 m top and the
floor it never reaches (the limited path, probe by probe, with no events)."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from hilbench.scenario import Scenario, run_scenario

CASES = {
    "no limits": (),
    "top 1.05 m (spills)": (("tank.height_m", 1.05),),
    "top 5 m + floor (never reached)": (("tank.height_m", 5.0), ("tank.floor", True)),
}
#: PID 12/15/3 with the ECU at 1 ms (its task at the sensors' sample), the sensors at the
#: DBC's 10 ms, 10 s after the step.
PRESET = (
    ("ecu.kp", 12),
    ("ecu.ki", 15),
    ("ecu.kd", 3),
    ("ecu.period_s", 0.001),
    ("ecu.phase_s", 0.0),
    ("sensors.level_period_s", 0.01),
    ("sensors.speed_period_s", 0.01),
    ("run.duration_s", 10.0),
)


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for label, settings in CASES.items():
            s = Scenario(name="PID 12/15/3").with_settings([*PRESET, *settings])
            best = float("inf")
            for _ in range(3):
                t0 = time.perf_counter()
                r = run_scenario(s, Path(tmp) / "run.log")
                best = min(best, time.perf_counter() - t0)
            print(
                f"{label:34s} {best:6.3f} s   spilled {r.plant['spilled_m3']:.6f} m^3 "
                f"in {r.plant['overflow_s']:.3f} s, peak {r.level_m.max():.4f} m"
            )


if __name__ == "__main__":
    main()
