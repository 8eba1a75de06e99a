"""How far the real-time gateway is from the wire model it runs (a benchmark, not a test).

Run from the project root::

    .venv/bin/python tools/gateway_timing.py                       # 60 s per delay row
    .venv/bin/python tools/gateway_timing.py --duration 5 --repeats 1 --json g.json

Rows 1-2: PID 12/15/3 at a 10 ms ECU period, ``--duration`` seconds after the step, in
real time on python-can ``virtual`` buses in this process (the nodes and the gateway are
threads; ``hilbench.realtime.run_realtime`` with a ``WireConfig``: the ECU on its own bus
behind the gateway), once with ``--bitrate 500k`` and once with ``--latency 0.005``. For
each: the gateway's added delay (send instant on the far side minus receive instant)
p50/p99/max against the model's delay for the same frames, and the lateness between them.

Rows 3+: the overshoot of ``--latency 0.02`` in real time (``--repeats`` runs of 3 s) and
in virtual time (``hilbench.scenario.run_scenario``, the same scenario), and without any
wire in virtual time, with the derivative kick's width in each real-time run (the first
voltage command after the step is 312 V and is held until the next voltage frame; about
5 points of overshoot per ms, README *Real time*).

Each row is one run (the overshoot rows list every run). The machine line says what they
were measured on.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

from benchmark import cpu_model  # tools/benchmark.py, beside this script

from hilbench.realtime import run_realtime
from hilbench.scenario import Scenario, run_scenario
from hilbench.wire import WireConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import kick_width_s  # the tests' reading of the kick, from the log

PID = Scenario(name="PID 12/15/3").with_settings(
    [
        ("run.step_at_s", 0.305),
    ]
)


def _fmt(s: dict[str, Any]) -> str:
    return "-" if not s.get("n") else f"{s['p50']:.0f} / {s['p99']:.0f} / {s['max']:.0f}"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per delay row (60)")
    p.add_argument("--repeats", type=int, default=3, help="real-time runs of --latency 0.02 (3)")
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args()
    load0 = os.getloadavg()
    out: dict[str, Any] = {
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "python": sys.version.split()[0],
            "loadavg_start": load0,
        },
        "delay": {},
        "overshoot": {},
    }
    with tempfile.TemporaryDirectory() as tmp:
        print(
            f"{'wire':18} {'frames':>7} {'added p50/p99/max us':>24} {'model p50/p99/max us':>24} "
            f"{'lateness p50/p99/max us':>26} {'load':>6}"
        )
        for label, wire in (
            ("--bitrate 500k", WireConfig(bitrate=500_000)),
            ("--latency 0.005", WireConfig(bitrate=None, latency_s=0.005)),
        ):
            sc = replace(PID.with_settings([("run.duration_s", args.duration)]), wire=wire)
            r = run_realtime(sc, Path(tmp) / "delay.log")
            w = r.wire or {}
            out["delay"][label] = {**w, "overshoot_pct": r.bench.figures()["overshoot_pct"]}
            print(
                f"{label:18} {w['added_delay_us']['n']:>7} {_fmt(w['added_delay_us']):>24} "
                f"{_fmt(w['model_delay_us']):>24} {_fmt(w['lateness_us']):>26} "
                f"{100 * w['load']:>5.1f}%",
                flush=True,
            )
        lat = WireConfig(bitrate=None, latency_s=0.02)
        virtual = run_scenario(
            replace(PID.with_settings([("run.duration_s", 3.0)]), wire=lat), Path(tmp) / "v.log"
        )
        plain = run_scenario(PID.with_settings([("run.duration_s", 3.0)]), Path(tmp) / "p.log")
        real = []
        for i in range(args.repeats):
            log = Path(tmp) / f"r{i}.log"
            rr = run_realtime(replace(PID.with_settings([("run.duration_s", 3.0)]), wire=lat), log)
            real.append(
                {
                    "overshoot_pct": rr.bench.figures()["overshoot_pct"],
                    "kick_ms": kick_width_s(log) * 1e3,
                    "lateness_us": (rr.wire or {}).get("lateness_us"),
                }
            )
        out["overshoot"] = {
            "virtual_latency_0.02": virtual.bench.figures()["overshoot_pct"],
            "virtual_no_wire": plain.bench.figures()["overshoot_pct"],
            "realtime_latency_0.02": real,
        }
        print(
            "\novershoot, --latency 0.02, 3 s: virtual time "
            f"{out['overshoot']['virtual_latency_0.02']:.2f} %"
            f" (no wire: {out['overshoot']['virtual_no_wire']:.2f} %); real time: "
            + ", ".join(f"{x['overshoot_pct']:.2f} % (kick {x['kick_ms']:.2f} ms)" for x in real)
        )
    out["machine"]["loadavg_end"] = os.getloadavg()
    m = out["machine"]
    print(
        f"machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}; load average (1 min) "
        f"{m['loadavg_start'][0]:.2f} at start, {m['loadavg_end'][0]:.2f} at end"
    )
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
