"""The README's fault table: the ECU (PID 12/15/3, 10 ms) under each fault, one run each.

.venv/bin/python tools/faults_before.py                # the ECU as it is: monitors on
.venv/bin/python tools/faults_before.py --no-monitors  # the ECU before them ("before")
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import can
import cantools
import numpy as np

from hilbench.scenario import Scenario, run_scenario

FAULTS = [
    (),
    ("drop:TankLevel@step+0.1-0.6",),
    ("drop:TankLevel:p=0.2",),
    ("delay:TankLevel:0.02@step+0-1",),
    ("crc:MotorVoltage@step+0.1-0.6",),
    ("counter:TankLevel@step+0.1-0.6",),
    ("freeze:TankLevel@step+0.1-0.6",),
    ("silence:plant@step+0.1-0.6",),
    ("silence:ecu@step+0.1-0.6",),
    ("send-error:ecu@step+0.1-0.6",),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument(
        "--no-monitors",
        action="store_true",
        help="the ECU without its fail-safe monitors (ecu.monitors.enabled)",
    )
    monitors = not parser.parse_args().no_monitors
    db = cantools.database.load_file("dbc/pump.dbc")
    vid = db.get_message_by_name("MotorVoltage").frame_id
    print(
        "| fault | overshoot % | settling s | peak level m | ECU voltage at step+0.6 s | "
        "rejected (ECU / plant) | send errors |"
    )
    print("| --- | ---: | ---: | ---: | ---: | --- | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for faults in FAULTS:
            s = Scenario(name="PID 12/15/3", faults=faults).with_settings(
                [
                    ("run.duration_s", 5.0),
                    ("ecu.monitors.enabled", monitors),
                ]
            )
            log = Path(tmp) / "f.log"
            r = run_scenario(s, log)
            t_v = [
                (m.timestamp, db.decode_message(vid, m.data)["Voltage"])
                for m in can.LogReader(str(log))
                if m.arbitration_id == vid and m.timestamp <= r.step_time_s + 0.6 + 1e-9
            ]
            v = t_v[-1][1] if t_v else float("nan")
            f = r.bench.figures()
            send = r.faults["send_errors"] if r.faults else 0
            print(
                f"| {', '.join(faults) or 'none'} | {f['overshoot_pct']:.2f} | "
                f"{f['settling_time_s'] or float('nan'):.3f} | {np.max(r.level_m):.3f} | "
                f"{v:.2f} V | "
                f"{r.ecu['rejected'] or '-'} / {r.plant['rejected'] or '-'} | {send} |"
            )


if __name__ == "__main__":
    main()
