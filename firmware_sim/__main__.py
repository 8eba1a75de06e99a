"""``python -m firmware_sim --bus socketcan:vcan0 --scenario FILE``: the pump ECU as a process,
in real time, until SIGINT/SIGTERM.

The ECU takes the ``[ecu]`` section (and ``[ecu.monitors]``) of a scenario file, the one the
harness runs; the options below override single settings (``--kp 9``, ``--set
ecu.monitors.stuck_time_s=3``). The bus and the DBC are the process's own options.

On a real bus the ECU is safe by default (``firmware_sim.safe``): output limits left unset
are 0..24 V, the tank 3 m, high-high 1.9 m (setpoints in [0, 1.9) m). ``--unsafe-ideal-ecu``
keeps the model's ideal, unlimited controller.

The SecOC key that authenticates the tester's commands comes from ``--key-file FILE``
(``ecu.key_file``) or the environment (``$HILBENCH_SECOC_KEY``, 32 hex digits), never from
the command line; without one the process refuses to start. ``--freshness-file FILE``
keeps the freshness of the last command taken in FILE, as a real ECU keeps it in
non-volatile memory: a restarted process goes on from it (it refuses a replay of anything it
took before, and takes the tester's next command). Without it a process starts from 0.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nodekit.cli import Flag, add_node_settings, node_main, node_parser, node_settings
from nodekit.retired import add_retired_options
from nodekit.settings import setting, validate
from pump_dbc import secoc

from .ecu import EcuConfig, PumpEcu
from .safe import (
    SAFE_HIGH_HIGH_M,
    SAFE_LIMITS_V,
    SAFE_TANK_HEIGHT_M,
    UNSAFE_OPTION,
    with_safe_defaults,
)


@dataclass(frozen=True)
class EcuSettings:
    """The ECU's sections of a scenario file."""

    ecu: EcuConfig = setting(doc="the ECU's calibration", factory=EcuConfig)

    def __post_init__(self) -> None:
        validate(self)


#: Short options for the settings an ECU process is most often started with.
FLAGS = (
    Flag("--kp", ("ecu.kp",), "GAIN"),
    Flag("--ki", ("ecu.ki",), "GAIN"),
    Flag("--kd", ("ecu.kd",), "GAIN"),
    Flag("--period", ("ecu.period_s",), "SECONDS"),
    Flag("--phase", ("ecu.phase_s",), "SECONDS"),
    Flag("--fixed-point", ("ecu.fixed_point",), "QM.N"),
    Flag(
        "--no-monitors",
        ("ecu.monitors.enabled",),
        const=False,
        help="E2E checks only: no deadlines, range, stuck or high-high monitors",
    ),
    Flag("--tank-height", ("ecu.monitors.tank_height_m",), "METRES"),
    Flag("--high-high", ("ecu.monitors.high_high_m",), "METRES"),
    Flag("--level-timeout", ("ecu.monitors.level_timeout_s",), "SECONDS"),
    Flag("--key-file", ("ecu.key_file",), "FILE"),
)


#: Options the ECU process had before it took a scenario file, and what replaced each.
RETIRED = {
    "--derivative-on": "ecu.derivative_on=error|measurement",
    "--derivative-filter": "ecu.derivative_filter_s=SECONDS",
    "--voltage-min": "ecu.limits_v=MIN,MAX",
    "--voltage-max": "ecu.limits_v=MIN,MAX",
    "--timeout-cycles": "ecu.monitors.timeout_cycles=N",
    "--recovery-frames": "ecu.monitors.recovery_frames=N",
    "--speed-timeout": "ecu.monitors.speed_timeout_s=SECONDS",
    "--stuck-time": "ecu.monitors.stuck_time_s=SECONDS",
    "--model-tolerance": "ecu.monitors.model_tolerance_m=METRES",
    "--tank-model": ("[ecu.monitors.tank_model] table (area_m2, outlet_s_per_m2, kf_rad_per_m3)"),
}


def _arguments(p: argparse.ArgumentParser) -> None:
    add_node_settings(p, EcuSettings(), FLAGS, "ECU (see firmware_sim.ecu and .monitors)")
    add_retired_options(p, RETIRED)
    lo, hi = SAFE_LIMITS_V
    p.add_argument(
        UNSAFE_OPTION,
        dest="unsafe_ideal_ecu",
        action="store_true",
        help="run the model's ideal ECU: no output limits but the DBC's (200 kV), no tank, "
        "no high-high. Without it, each of those left unset is safe: "
        f"ecu.limits_v {lo:g},{hi:g} V, ecu.monitors.tank_height_m {SAFE_TANK_HEIGHT_M:g} m, "
        f"ecu.monitors.high_high_m {SAFE_HIGH_HIGH_M:g} m",
    )
    p.add_argument(
        "--freshness-file",
        type=Path,
        metavar="FILE",
        help="keep the freshness of the last command taken in FILE (read at start, written "
        "whenever a command is taken), as a real ECU keeps it in non-volatile memory: a "
        "restarted process then refuses replays of the commands it took before and takes "
        "the tester's next one (default: none, start from 0)",
    )


class KeptFreshness:
    """The ECU, its command freshness kept in ``path`` (``--freshness-file``): read before
    the first step, written whenever a step took a command (before that step's frames go
    out). A write that fails is said once on stderr; the ECU runs on, refusing replays
    for as long as the process lives."""

    def __init__(self, ecu: PumpEcu, path: Path) -> None:
        self.ecu = ecu
        self.path = path
        self.name = ecu.name
        self.rx_ids = ecu.rx_ids
        self.counters = ecu.counters
        try:
            ecu.command_freshness = secoc.read_freshness(path)
        except OSError as err:
            raise ValueError(f"--freshness-file {path}: cannot read it: {err.strerror}") from None
        except ValueError as err:
            raise ValueError(f"--freshness-file {err}") from None
        self._kept = ecu.command_freshness
        self._warned = False

    def next_deadline(self) -> float:
        return self.ecu.next_deadline()

    def step(self, now: float, inbox: list[Any]) -> list[Any]:
        out = self.ecu.step(now, inbox)
        fresh = self.ecu.command_freshness
        if fresh != self._kept:
            try:
                secoc.write_freshness(self.path, fresh)
            except OSError as err:
                if not self._warned:
                    self._warned = True
                    print(
                        f"{PROG}: --freshness-file {self.path}: cannot write it "
                        f"({err.strerror}): a restart would take replays of this run's commands",
                        file=sys.stderr,
                    )
            else:
                self._kept = fresh
        return out


def _build(args: argparse.Namespace, db: Any) -> PumpEcu | KeptFreshness:
    config = node_settings(args, EcuSettings(), FLAGS).ecu
    if not args.unsafe_ideal_ecu:
        config = with_safe_defaults(config)
    key = (
        secoc.read_key_file(config.key_file)
        if config.key_file is not None
        else secoc.key_from_environment()
    )
    # The settings are checked first (building the ECU checks them against the DBC), then
    # the key: a bad option is reported as itself, whatever the environment holds.
    ecu = PumpEcu(db, config, key=bytes(secoc.KEY_BYTES) if key is None else key)
    if key is None:
        raise ValueError(
            f"no SecOC key: give --key-file FILE (ecu.key_file) or ${secoc.KEY_ENV} "
            f"({2 * secoc.KEY_BYTES} hex digits)"
        )
    return ecu if args.freshness_file is None else KeptFreshness(ecu, args.freshness_file)


PROG, DESCRIPTION = "firmware_sim", "The pump ECU on a CAN bus, in real time."


def build_parser() -> argparse.ArgumentParser:
    """The process's whole command line (the docs' CLI reference renders it)."""
    return node_parser(PROG, DESCRIPTION, _arguments)


def main(argv: list[str] | None = None) -> int:
    return node_main(PROG, DESCRIPTION, _arguments, _build, argv)


if __name__ == "__main__":
    sys.exit(main())
