"""Do the ECU's fail-safe monitors stay quiet in the bench's normal runs?

``python tools/failsafe_normal_runs.py``: every paper case at the paper preset (1 ms), at
10 ms, on the 12-bit level and 8-bit speed variants (10 ms), on a 500 kbit/s wire with
0.2 ms latency and 0.1 ms jitter (1 ms), behind a 25 ms wire at 20 ms, with 5 mm of level
noise, on a plant with other A, Rf and Kf (the ECU's model is calibrated with them), and
with the ECU limited to 0..24 V (so the stuck-sensor monitor is armed: "hard" is 12 V) --
each with a 3 m tank, high-high at 1.9 m and the model check at 0.2 m (the fault matrix's
values). Prints the faults counted per run and the model check's largest residual. A fault
is a false alarm (exit 1) unless its condition really held: a high-high trip where the true
level reached high-high is the monitor doing its job, and is listed as such.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from hilbench.paper import PAPER_CASES
from hilbench.scenario import Scenario, run_scenario

ROOT = Path(__file__).resolve().parent.parent
#: The ECU at 1 ms with its task at the sensors' sample, the sensors at the DBC's 10 ms.
BENCH = (
    ("ecu.period_s", 0.001),
    ("ecu.phase_s", 0.0),
    ("sensors.level_period_s", 0.01),
    ("sensors.speed_period_s", 0.01),
)
HIGH_HIGH_M = 1.9
TANK = (("ecu.monitors.tank_height_m", 3.0), ("ecu.monitors.high_high_m", HIGH_HIGH_M))
MODEL_TOLERANCE_M = 0.2
TEN_MS = (
    ("ecu.period_s", 0.01),
    ("sensors.level_period_s", 0.01),
    ("sensors.speed_period_s", 0.01),
)
VARIANTS = {
    "1 ms": (),
    "10 ms": TEN_MS,
    "12-bit, 10 ms": (*TEN_MS, ("dbc.file", str(ROOT / "dbc" / "variants" / "level_12bit.dbc"))),
    "speed 8-bit": (*TEN_MS, ("dbc.file", str(ROOT / "dbc" / "variants" / "speed_8bit.dbc"))),
    "wire 25 ms": (("ecu.period_s", 0.02), ("wire.bitrate", 500_000), ("wire.latency_s", 0.025)),
    "noise 5 mm": (("sensors.level.noise_m", 0.005), ("sensors.level.seed", 1)),
    "A .7 Rf .4 Kf 1.3": (("plant.A", 0.7), ("plant.Rf", 0.4), ("plant.Kf", 1.3)),
    "wire 500k": (("wire.bitrate", 500_000), ("wire.latency_s", 0.0002), ("wire.jitter_s", 0.0001)),
    "0..24 V, 10 ms": (*TEN_MS, ("ecu.limits_v", (0.0, 24.0)), ("actuator.supply_v", (0.0, 24.0))),
}


def main() -> int:
    bad = 0
    worst = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for label, settings in VARIANTS.items():
            for case in PAPER_CASES:
                gains = {"kp": 0.0, "ki": 0.0, "kd": 0.0, **case.gains_dict()}
                s = Scenario(name=case.name).with_settings(
                    [
                        ("run.open_loop", case.open_loop),
                        *BENCH,
                        *((f"ecu.{k}", v) for k, v in gains.items()),
                        *TANK,
                        *settings,
                    ]
                )
                s = s.with_model_check(MODEL_TOLERANCE_M)
                r = run_scenario(s, Path(tmp) / "run.log")
                faults = dict(r.ecu["faults"])
                if "HIGH_HIGH" in faults and max(r.level_m) >= HIGH_HIGH_M:
                    faults["HIGH_HIGH"] = "(true: the level reached high-high)"
                    bad += len(faults) > 1
                else:
                    bad += bool(faults)
                residual = r.ecu["model_residual_max_m"]
                worst = max(worst, residual)
                print(
                    f"{label:17s} {case.name:12s} peak {max(r.level_m):6.3f} m  "
                    f"residual {residual * 1e3:6.2f} mm  faults {faults or 'none'}  "
                    f"failsafe {r.ecu['failsafe_entries']}"
                )
    print(f"{bad} runs with a false alarm; largest model residual {worst * 1e3:.2f} mm")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
