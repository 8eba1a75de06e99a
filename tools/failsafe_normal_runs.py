"""Do the ECU's fail-safe monitors stay quiet in the bench's normal runs?

``python tools/failsafe_normal_runs.py``: every paper case at the paper preset (1 ms), at
10 ms, on the 12-bit level variant (10 ms), on a 500 kbit/s wire with 0.2 ms latency and
0.1 ms jitter (1 ms), and with the ECU limited to 0..24 V (so the stuck-sensor monitor is
armed: "hard" is 12 V) -- each with a 3 m tank and high-high at 2.5 m (the values the
README suggests). Prints the faults counted per run; any fault is a failure (exit 1).
"""

from __future__ import annotations

import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from hilbench.paper import PAPER_CASES
from hilbench.scenario import Scenario, run_scenario
from hilbench.wire import WireConfig

ROOT = Path(__file__).resolve().parent.parent
TANK = {"ecu_tank_height_m": 3.0, "ecu_high_high_m": 2.5}
VARIANTS = {
    "1 ms": {},
    "10 ms": {"ecu_period_s": 0.01, "level_period_s": 0.01, "speed_period_s": 0.01},
    "12-bit, 10 ms": {"ecu_period_s": 0.01, "level_period_s": 0.01, "speed_period_s": 0.01,
                      "dbc": str(ROOT / "dbc" / "variants" / "level_12bit.dbc")},
    "wire 500k": {"wire": WireConfig(bitrate=500_000, latency_s=0.0002, jitter_s=0.0001)},
    "0..24 V, 10 ms": {"ecu_period_s": 0.01, "level_period_s": 0.01, "speed_period_s": 0.01,
                       "ecu_limits_v": (0.0, 24.0), "supply_v": (0.0, 24.0)},
}


def main() -> int:
    bad = 0
    with tempfile.TemporaryDirectory() as tmp:
        for label, fields in VARIANTS.items():
            for case in PAPER_CASES:
                s = Scenario(case.name, open_loop=case.open_loop, **case.gains_dict(), **TANK)
                s = replace(s, **fields)
                r = run_scenario(s, Path(tmp) / "run.log")
                faults = r.ecu["faults"]
                bad += bool(faults)
                print(f"{label:15s} {case.name:12s} peak {max(r.level_m):6.3f} m  "
                      f"faults {faults or 'none'}  failsafe {r.ecu['failsafe_entries']}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
