"""Benchmark of ``hilbench sweep``: runs per second on 1 and 2 workers, and flat memory.

Run from the project root::

    .venv/bin/python tools/sweep_benchmark.py                 # 1000 runs, 1 and 2 workers
    .venv/bin/python tools/sweep_benchmark.py --runs 100      # a smoke run
    .venv/bin/python tools/sweep_benchmark.py --logs          # also: keeping every log
    .venv/bin/python tools/sweep_benchmark.py --json sweep-bench.json

The sweep: the paper's five closed-loop controllers x ``ecu.phase_s`` (10 values, 0-9 ms)
x ``plant.Kf`` (``--runs`` / 50 values around the paper's 1.0), each run 5 s after the
step at the 10 ms ECU period of ``hilbench run`` (0.5 s before the step: 5.5 s simulated),
through ``run_sweep`` with a ``ProcessPoolExecutor`` of N workers, rows to a temporary
directory, no plots. The wall time includes starting the workers (they import the bench
once each). Runs/s is runs over that wall time.

CPU ms/run is the workers' CPU time (user + system, from ``RUSAGE_CHILDREN``) over the
runs, worker start-up included: on a machine shared with other work the wall figures are
pessimistic, and ``1000 / CPU ms/run`` is the rate per worker that had a core to itself.

Memory: at a quarter of the runs and at the end, the parent's resident set (VmRSS) and
each worker's resident set and peak (VmRSS, VmHWM, from /proc): if rows were kept in
memory the parent would grow with the runs; it must not. The target (>= 30 runs/s on 2
workers) is printed with PASS/MISS; the exit status is 0 whatever the verdict: this is a
benchmark, not a test.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from hilbench.pool import worker_init
from hilbench.predict import predict_metrics
from hilbench.sweep import SweepSpec, parse_sweep, run_sweep
from nodekit.cli import positive_int

sys.path.insert(0, str(Path(__file__).resolve().parent))  # also when loaded, not run
from benchmark import machine_info  # tools/benchmark.py, beside this script

TARGET_RUNS_PER_S = 30.0  #: on 2 workers (the issue)
PHASES = 10


def spec_for(runs: int, duration_s: float = 5.0) -> SweepSpec:
    """``runs`` (rounded up to a multiple of 50) runs at 10 ms: 5 x 10 x runs/50."""
    kf_n = max(1, -(-runs // (5 * PHASES)))
    kf = [round(0.8 + 0.4 * i / max(1, kf_n - 1), 6) for i in range(kf_n)] if kf_n > 1 else [1.0]
    data = {
        "base": {"run.duration_s": duration_s, "ecu.period_s": 0.01},
        "grid": {"ecu.phase_s": [round(0.001 * i, 3) for i in range(PHASES)], "plant.Kf": kf},
    }
    return parse_sweep(data, "<sweep benchmark>")


def _status(pid: int | str) -> dict[str, int]:
    """VmRSS and VmHWM of a process, in KiB (Linux /proc)."""
    out: dict[str, int] = {}
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("VmRSS", "VmHWM"):
                    out[key] = int(value.split()[0])
    except OSError:
        pass
    return out


def measure(spec: SweepSpec, workers: int, logs: bool, predict: bool = False) -> dict[str, Any]:
    out = Path(tempfile.mkdtemp(prefix="hilbench-sweep-bench-"))
    samples: list[dict[str, Any]] = []
    checkpoints = {max(1, spec.total // 4), spec.total}
    pool = ProcessPoolExecutor(max_workers=workers, initializer=worker_init)

    def progress(done: int, total: int) -> None:
        if done in checkpoints:
            procs = getattr(pool, "_processes", None) or {}
            samples.append(
                {
                    "done": done,
                    "parent": _status("self"),
                    "workers": [_status(pid) for pid in list(procs)],
                }
            )

    t0 = time.perf_counter()
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        summary = run_sweep(
            spec,
            out,
            executor=pool,
            progress=progress,
            logs=logs,
            plot=False,
            predictor=predict_metrics if predict else None,
        )
    finally:
        pool.shutdown(wait=True)
    wall = time.perf_counter() - t0
    children = resource.getrusage(resource.RUSAGE_CHILDREN)  # the workers, once reaped
    cpu = (children.ru_utime - children0.ru_utime) + (children.ru_stime - children0.ru_stime)
    disk = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    csv_bytes = summary.csv.stat().st_size
    shutil.rmtree(out)
    return {
        "workers": workers,
        "logs": logs,
        "predict": predict,
        "runs": summary.runs,
        "errors": summary.errors,
        "wall_s": wall,
        "runs_per_s": summary.runs / wall,
        "disk_bytes": disk,
        "cpu_ms_per_run": cpu / max(1, summary.runs) * 1e3,
        "csv_bytes": csv_bytes,
        "memory": samples,
    }


def _mib(kib: int | None) -> str:
    return "-" if kib is None else f"{kib / 1024:.1f}"


def report(results: list[dict[str, Any]], machine: dict[str, Any]) -> str:
    head = (
        f"{'workers':>7} {'logs':>5} {'predict':>7} {'runs':>6} {'wall s':>8} {'runs/s':>8} "
        f"{'CPU ms/run':>10} {'disk MB':>8}   parent RSS MiB (at runs)   "
        "worker RSS/peak MiB (at a quarter -> at the end)"
    )
    lines = [
        (
            f"machine: {machine['cpu']}, {machine['cores_usable']} usable cores, "
            f"Python {machine['python']}, load average before {machine['loadavg']}"
        ),
        head,
    ]
    for r in results:
        mem = r["memory"]
        parent = ", ".join(f"{_mib(m['parent'].get('VmRSS'))} ({m['done']})" for m in mem)
        last = mem[-1]["workers"] if mem else []
        first = mem[0]["workers"] if mem else []
        work = "; ".join(
            f"{_mib(a.get('VmRSS'))}/{_mib(a.get('VmHWM'))} -> "
            f"{_mib(b.get('VmRSS'))}/{_mib(b.get('VmHWM'))}"
            for a, b in zip(first, last)
        )
        lines.append(
            f"{r['workers']:>7} {'kept' if r['logs'] else 'no':>5} "
            f"{'yes' if r.get('predict') else 'no':>7} {r['runs']:>6} "
            f"{r['wall_s']:>8.1f} {r['runs_per_s']:>8.1f} {r['cpu_ms_per_run']:>10.1f} "
            f"{r['disk_bytes'] / 1e6:>8.1f}"
            f"   {parent}   {work}"
        )
    two = [r for r in results if r["workers"] == 2 and not r["logs"] and not r.get("predict")]
    if two:
        rate = two[0]["runs_per_s"]
        verdict = "PASS" if rate >= TARGET_RUNS_PER_S else "MISS"
        lines.append(f"target >= {TARGET_RUNS_PER_S:g} runs/s on 2 workers: {rate:.1f} {verdict}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument(
        "--runs",
        type=positive_int,
        default=1000,
        help="runs per sweep, rounded up to a multiple of 50 (default 1000)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        nargs="+",
        default=[1, 2],
        help="worker counts to measure (default 1 2)",
    )
    parser.add_argument(
        "--logs",
        action="store_true",
        help="also measure the sweep keeping every run's log (on the largest worker count)",
    )
    parser.add_argument(
        "--predict",
        action="store_true",
        help="also measure the sweep with the analytic prediction per run, as "
        "`hilbench sweep` runs it (on the largest worker count)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=5.0,
        help="seconds after the step per run (default 5; shorter for a smoke run)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the results here")
    args = parser.parse_args(argv)
    spec = spec_for(args.runs, args.duration)
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    results = [measure(spec, w, logs=False) for w in args.workers]
    if args.logs:
        results.append(measure(spec, max(args.workers), logs=True))
    if args.predict:
        results.append(measure(spec, max(args.workers), logs=False, predict=True))
    machine = {**machine_info(), "loadavg": load}
    print(report(results, machine))
    if args.json is not None:
        args.json.write_text(json.dumps({"machine": machine, "results": results}, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
