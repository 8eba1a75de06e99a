"""The pump ECU's fail-safe (firmware_sim.ecu): monitors, state machine, status frame.

``PumpEcu.step`` is driven directly in virtual time (1 ms control period) with frames built
here with cantools from the DBC (and cantools' own E2E profile 2 CRC), as the plant and the
tester would send them, and the ECU's frames are decoded with cantools: the ECU is checked
against the contract, not against its own codec. The thresholds the tests expect are the
documented defaults, and the deadlines are computed from the DBC's ``GenMsgCycleTime``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

import can
import cantools
import pytest
from cantools.autosar import compute_profile2_crc

import pump_dbc
from conftest import DBC, Commander, scenario_1ms, sender_frame
from firmware_sim import EcuConfig, EcuState, Mode, MonitorConfig, PumpEcu, TankModel

DB = cantools.database.load_file(str(DBC), strict=True)
LEVEL_CYCLE_MS = DB.get_message_by_name("TankLevel").cycle_time  # 10
SETPOINT_CYCLE_MS = DB.get_message_by_name("LevelSetpoint").cycle_time  # 100
#: The rig's ECU: PID 12/15/3 at 1 ms in a 3 m tank with high-high at 2.5 m.
PID = {"kp": 12, "ki": 15, "kd": 3, "period_s": 0.001, "phase_s": 0.0}
TANK = {"tank_height_m": 3.0, "high_high_m": 2.5}
FAULT_BITS = (
    "FaultNoLevel",
    "FaultRxCrc",
    "FaultRxCounter",
    "FaultRxAuth",
    "FaultRxFreshness",
    "FaultLevelTimeout",
    "FaultLevelRange",
    "FaultLevelStuck",
    "FaultHighHigh",
    "FaultSetpointTimeout",
    "FaultSetpointRange",
    "FaultRxLength",
    "FaultLevelModel",
    "FaultSpeedTimeout",
    "ResetNeeded",
)


def _frame(name: str, t: float, db=DB, **values) -> can.Message:
    return sender_frame(name, t, db, **values)


class Rig:
    """The ECU with a plant sending the level every LEVEL_CYCLE_MS and a tester sending the
    setpoint every SETPOINT_CYCLE_MS (each with its own alive counter); ``level`` or
    ``setpoint`` None: that sender is silent. ``speed`` (rad/s, None by default: silent):
    the tachometer, sent right after each level frame. ``inject`` adds frames to the next
    step. ``limits_v``: the ECU's output limits (min, max); ``monitors``: ``MonitorConfig``
    fields on top of ``TANK``."""

    def __init__(self, limits_v: tuple[float, float] | None = None, **monitors) -> None:
        self.ecu = PumpEcu(
            pump_dbc.load(DBC),
            EcuConfig(**PID, limits_v=limits_v, monitors=MonitorConfig(**(TANK | monitors))),
        )
        self.ms = 0
        self.level: float | None = 0.5
        self.setpoint: tuple[float, int] | None = (1.0, Mode.AUTO)
        self.speed: float | None = None
        self.counters = {"TankLevel": 0, "PumpSpeed": 0}
        self.commander = Commander(DB)  # the tester's counter, freshness and key
        self.pending: list[can.Message] = []
        self.voltage: dict[int, float] = {}  # ms -> commanded V
        self.state: dict[int, EcuState] = {}  # ms -> ecu.state after the step
        self.status: dict[int, dict] = {}  # ms -> decoded EcuStatus

    def level_frame(self, t: float, value: float, *, refused: bool = False) -> can.Message:
        """The plant's next level frame; ``refused``: one the ECU will refuse (its counter
        is used again by the next frame, as the ECU never accepted it)."""
        c = self.counters["TankLevel"]
        if not refused:
            self.counters["TankLevel"] = (c + 1) % 16
        return _frame("TankLevel", t, Counter=c, Level=value)

    def inject(self, *frames: can.Message) -> None:
        self.pending.extend(frames)

    def run(self, until_ms: int, each: Callable[[int], None] | None = None) -> None:
        """Step at every ms up to and including ``until_ms``."""
        while self.ms <= until_ms:
            ms, t = self.ms, self.ms / 1000
            if each is not None:
                each(ms)
            inbox, self.pending = self.pending, []
            if self.level is not None and ms % LEVEL_CYCLE_MS == 0:
                inbox.append(self.level_frame(t, self.level))
            if self.speed is not None and ms % LEVEL_CYCLE_MS == 0:
                c = self.counters["PumpSpeed"]
                self.counters["PumpSpeed"] = (c + 1) % 16
                inbox.append(_frame("PumpSpeed", t, Counter=c, Speed=self.speed))
            if self.setpoint is not None and ms % SETPOINT_CYCLE_MS == 0:
                inbox.append(
                    self.commander.frame(t, Setpoint=self.setpoint[0], Mode=int(self.setpoint[1]))
                )
            for msg in self.ecu.step(t, inbox):
                m = DB.get_message_by_frame_id(msg.arbitration_id)
                if m.name == "MotorVoltage":
                    self.voltage[ms] = m.decode(msg.data)["Voltage"]
                elif m.name == "EcuStatus":
                    self.status[ms] = m.decode(msg.data, decode_choices=False)
            self.state[ms] = self.ecu.state
            self.ms += 1

    def last_status(self) -> dict:
        return self.status[max(self.status)]


def _faults(status: dict) -> set[str]:
    return {name for name in FAULT_BITS if status[name]}


def test_normal_traffic_trips_nothing():
    """3 s of good frames, the level moving and still, commands large and small: RUN, every
    fault bit 0 in every status frame, nothing counted."""
    rig = Rig(limits_v=(-24.0, 24.0))

    def each(ms: int) -> None:
        rig.level = 0.5 + 0.4 * math.sin(ms / 300) if ms < 2000 else 1.0

    rig.run(3000, each)
    assert set(rig.state.values()) == {EcuState.RUN}
    assert all(not _faults(s) for s in rig.status.values())
    assert {s["State"] for s in rig.status.values()} == {EcuState.RUN}
    assert rig.ecu.counters.faults == {} and rig.ecu.counters.rejected == {}


def test_losing_the_level_puts_the_pump_at_0_v_within_the_timeout():
    """Last level frame at 100 ms; timeout 5 x 10 ms (the DBC's cycle time): still RUN at
    150 ms (50 ms old, not more), FAILSAFE at 0 V from 151 ms, i.e. within timeout + 1 period."""
    timeout_ms = 5 * LEVEL_CYCLE_MS
    rig = Rig()
    rig.run(100)
    rig.level = None
    rig.run(300)
    assert rig.state[100 + timeout_ms] is EcuState.RUN and rig.voltage[100 + timeout_ms] != 0
    assert rig.state[101 + timeout_ms] is EcuState.FAILSAFE
    assert all(rig.voltage[ms] == 0.0 for ms in range(101 + timeout_ms, 301))
    status = rig.status[160]
    assert status["State"] == EcuState.FAILSAFE and _faults(status) == {"FaultLevelTimeout"}
    named = DB.decode_message("EcuStatus", DB.encode_message("EcuStatus", status))
    assert str(named["State"]) == "FAILSAFE"
    assert rig.ecu.counters.faults == {"LEVEL_TIMEOUT": 1}
    assert rig.ecu.counters.failsafe_entries == 1


def test_recovery_needs_exactly_5_consecutive_good_frames():
    """Frames come back at 400, 410, ...: FAILSAFE through the 4th (430 ms), RUN with the
    5th (440 ms); the PID restarts (no integral carried through the fault)."""
    rig = Rig()
    rig.run(100)
    rig.level = None
    rig.run(399)
    rig.level = 0.5
    rig.run(450)
    assert all(rig.state[ms] is EcuState.FAILSAFE for ms in range(151, 440))
    assert rig.voltage[439] == 0.0
    assert rig.state[440] is EcuState.RUN
    # First cycle after the reset: P = 12 * 0.5, I = 15 * 0.5 * 1 ms, D = 0 (first sample).
    assert rig.voltage[440] == pytest.approx(6.0075, abs=1e-3)
    assert rig.last_status()["FaultLevelTimeout"] == 0


def test_a_bad_frame_during_recovery_restarts_the_count():
    """A CRC error at 425 ms (between the 3rd and 4th good frame): 5 more good frames are
    needed, so RUN comes with the frame at 470 ms, not 440 ms."""
    rig = Rig()
    rig.run(100)
    rig.level = None
    rig.run(399)
    rig.level = 0.5
    rig.run(424)
    bad = rig.level_frame(0.425, 0.5, refused=True)
    bad.data[0] ^= 0xFF
    rig.inject(bad)
    rig.run(480)
    assert rig.state[469] is EcuState.FAILSAFE and rig.state[470] is EcuState.RUN
    assert rig.ecu.counters.rejected == {"TankLevel:wrong_crc": 1}


def test_crc_counter_and_length_monitors_trip_on_their_own_condition():
    rig = Rig()
    rig.run(20)
    bad_crc = rig.level_frame(0.021, 1.7, refused=True)
    bad_crc.data[0] ^= 0x01
    rig.inject(bad_crc)
    rig.run(30)
    assert _faults(rig.status[30]) == {"FaultRxCrc"} and rig.status[30]["RxErrorCount"] == 1
    assert rig.ecu.level_m == 0.5  # the frame's value was not used
    # A repeated counter: stale data, refused.
    rig.counters["TankLevel"] = (rig.counters["TankLevel"] - 1) % 16
    rig.run(40)
    assert _faults(rig.status[40]) == {"FaultRxCounter"} and rig.status[40]["RxErrorCount"] == 2
    rig.run(50)
    assert _faults(rig.status[50]) == set()
    # A skipped counter: fresh data, used, but reported.
    rig.counters["TankLevel"] = (rig.counters["TankLevel"] + 3) % 16
    rig.run(60)
    assert _faults(rig.status[60]) == {"FaultRxCounter"} and rig.status[60]["RxErrorCount"] == 2
    short = rig.level_frame(0.061, 0.5, refused=True)
    short.data = short.data[:7]
    short.dlc = 7
    rig.inject(short)
    rig.run(70)
    assert _faults(rig.status[70]) == {"FaultRxLength"} and rig.status[70]["RxErrorCount"] == 3
    rig.run(80)
    assert _faults(rig.status[80]) == set()
    assert set(rig.state.values()) == {EcuState.RUN}  # none of these is a level fault


@pytest.mark.parametrize(
    "value,trips", [(3.0, False), (3.001, True), (-0.05, False), (-0.051, True)]
)
def test_range_monitor_trips_outside_the_tank(value, trips):
    """Plausible: [-0.05, 3] m (margin and tank height). Outside: the value is not used,
    FAILSAFE at 0 V; 5 good frames later, RUN. (3 m is above high-high: use monitors of
    the range alone by raising high-high to the tank height.)"""
    rig = Rig(high_high_m=3.0 if value <= 3.0 else 2.5)
    rig.run(19)
    rig.level = value
    rig.run(20)
    if value == 3.0:  # at high-high = tank height: the high-high monitor, not the range one
        assert _faults(rig.status[20]) == {"FaultHighHigh", "ResetNeeded"}
        return
    assert (rig.state[20] is EcuState.FAILSAFE) is trips
    assert ("FaultLevelRange" in _faults(rig.status[20])) is trips
    assert (rig.ecu.level_m == 0.5) is trips
    if trips:
        assert rig.voltage[20] == 0.0
        assert rig.ecu.counters.rejected == {"TankLevel:out_of_range": 1}
        rig.level = 0.5
        rig.run(80)
        assert rig.state[69] is EcuState.FAILSAFE and rig.state[70] is EcuState.RUN


def test_a_nan_level_is_implausible():
    """A DBC whose Level is a float32 can carry NaN: refused as out of range."""
    text = (
        DBC.read_text().replace(
            'SG_ Level : 16|32@1- (1E-006,0) [-2000|2000] "m" ECU,TESTER',
            'SG_ Level : 16|32@1- (1,0) [-2000|2000] "m" ECU,TESTER',
        )
        + "SIG_VALTYPE_ 272 Level : 1;\n"
    )
    db = cantools.database.load_string(text, strict=True)
    assert db.get_message_by_name("TankLevel").get_signal_by_name("Level").is_float
    ecu = PumpEcu(db, EcuConfig(kp=12, ki=0, kd=0, period_s=0.001, phase_s=0.0))
    data_id = db.get_message_by_name("TankLevel").dbc.attributes["E2EDataID"].value

    def level(counter: int, value: float) -> can.Message:
        data = bytearray(bytes([0, counter]) + struct.pack("<f", value) + bytes(2))
        data[0] = compute_profile2_crc(bytes(data), data_id)
        return can.Message(arbitration_id=0x110, is_extended_id=False, data=data)

    ecu.step(0.0, [level(0, 0.5)])
    assert ecu.state is EcuState.RUN
    out = ecu.step(0.001, [level(1, float("nan"))])
    assert ecu.state is EcuState.FAILSAFE and ecu.level_m == 0.5
    assert DB.decode_message(0x100, out[0].data)["Voltage"] == 0.0


def test_stuck_sensor_trips_after_2_s_of_a_hard_command_and_latches_until_reset():
    """Limits 0..24 V: "hard" is >= 0.5 x 24 = 12 V. Setpoint 2 m, level frozen at 0.5 m:
    the PID asks 12 V or more from the first cycle (0 ms); the monitor sees it from the
    next cycle (1 ms) and trips 2 s after that. Latched: good, moving frames do not clear
    it; a RESET frame does (and puts the ECU in STOP)."""
    rig = Rig(limits_v=(0.0, 24.0))
    rig.setpoint = (2.0, Mode.AUTO)
    rig.run(2000)
    assert rig.voltage[0] >= 12.0  # 12 x 1.5 + I (D: no kick on the first sample)
    assert rig.state[2000] is EcuState.RUN
    rig.run(2010)
    assert rig.state[2001] is EcuState.FAILSAFE and rig.voltage[2001] == 0.0
    assert _faults(rig.status[2010]) == {"FaultLevelStuck", "ResetNeeded"}

    def moving(ms: int) -> None:
        rig.level = 0.5 + ms * 1e-5

    rig.run(3050, moving)
    assert rig.state[3050] is EcuState.FAILSAFE  # latched
    rig.inject(rig.commander.frame(3.051, Setpoint=2.0, Mode=int(Mode.RESET)))
    rig.run(3060, moving)
    assert rig.state[3051] is EcuState.RUN and rig.ecu.mode is Mode.STOP
    assert rig.voltage[3051] == 0.0
    assert _faults(rig.status[3060]) == set()
    rig.run(3200, moving)  # the cyclic AUTO frame at 3100 ms resumes control
    assert rig.ecu.mode is Mode.AUTO and rig.voltage[3200] > 12.0
    assert rig.ecu.counters.resets == 1 and rig.ecu.counters.faults == {"LEVEL_STUCK": 1}


def test_stuck_monitor_ignores_a_still_level_under_a_light_command_or_a_moving_one():
    rig = Rig(limits_v=(0.0, 24.0))
    rig.setpoint = (0.9, Mode.AUTO)  # P = 12 * 0.4 = 4.8 V (+ I): under 12 V for 0.1 s
    rig.level = 0.9 - 0.4
    rig.run(50)
    rig.setpoint = (0.5, Mode.AUTO)  # now the error is 0: a still level at a light command
    rig.run(3000)
    assert set(rig.state.values()) == {EcuState.RUN}
    rig = Rig(limits_v=(0.0, 24.0))
    rig.setpoint = (2.0, Mode.AUTO)

    def rising(ms: int) -> None:  # 2.1 um per frame: more than the 1 um step
        rig.level = 0.5 + (ms // 10) * 2.1e-6

    rig.run(5000, rising)
    assert set(rig.state.values()) == {EcuState.RUN}


@pytest.mark.parametrize("setpoint,mode", [(2.4, Mode.AUTO), (10.0, Mode.OPEN_LOOP)])
def test_high_high_stops_the_pump_whatever_the_setpoint_and_latches(setpoint, mode):
    rig = Rig()
    rig.setpoint = (setpoint, mode)
    rig.level = 2.4999
    rig.run(100)
    assert set(rig.state.values()) == {EcuState.RUN} and rig.voltage[100] != 0
    rig.level = 2.5
    rig.run(200)
    assert rig.state[110] is EcuState.FAILSAFE
    assert all(rig.voltage[ms] == 0.0 for ms in range(110, 201))
    assert _faults(rig.status[110]) == {"FaultHighHigh", "ResetNeeded"}
    rig.level = 1.0
    rig.run(1000)
    assert rig.state[1000] is EcuState.FAILSAFE and rig.voltage[1000] == 0.0
    rig.inject(rig.commander.frame(1.001, Setpoint=0.0, Mode=int(Mode.RESET)))
    rig.run(1010)
    assert rig.state[1001] is EcuState.RUN and not _faults(rig.status[1010])


def test_reset_while_the_condition_holds_latches_again():
    rig = Rig()
    rig.level = 2.6
    rig.run(50)
    rig.inject(rig.commander.frame(0.051, Setpoint=0.0, Mode=int(Mode.RESET)))
    rig.run(60)
    assert rig.state[51] is EcuState.FAILSAFE
    assert rig.ecu.counters.faults == {"HIGH_HIGH": 2}


@pytest.mark.parametrize("bad", [2.5, 2.6, -0.001, 12.0])
def test_a_setpoint_outside_the_tank_is_rejected_and_reported(bad):
    """AUTO accepts [0, high-high) = [0, 2.5) m; outside: refused (the last setpoint kept),
    counted, reported once in FaultSetpointRange; the loop keeps running."""
    rig = Rig()
    rig.setpoint = (1.0, Mode.AUTO)
    rig.run(50)
    rig.inject(rig.commander.frame(0.051, Setpoint=bad, Mode=int(Mode.AUTO)))
    rig.run(70)
    assert rig.ecu.setpoint_m == 1.0
    assert rig.ecu.counters.rejected == {"LevelSetpoint:setpoint_range": 1}
    assert _faults(rig.status[60]) == {"FaultSetpointRange"} and rig.status[60]["RxErrorCount"] == 1
    assert _faults(rig.status[70]) == set()
    assert set(rig.state.values()) == {EcuState.RUN}


@pytest.mark.parametrize("good,mode", [(0.0, Mode.AUTO), (2.499, Mode.AUTO), (5.0, Mode.OPEN_LOOP)])
def test_setpoints_in_range_and_open_loop_voltages_are_accepted(good, mode):
    rig = Rig()
    rig.setpoint = (good, mode)
    rig.run(20)
    assert rig.ecu.setpoint_m == pytest.approx(good, abs=1e-6)
    assert rig.ecu.counters.rejected == {}


def test_without_a_tank_only_nan_and_inf_are_implausible():
    """The defaults (no tank, no high-high): a 10 m step and a level of -1 m are normal."""
    rig = Rig(tank_height_m=None, high_high_m=None)
    rig.setpoint = (10.0, Mode.AUTO)
    rig.level = -1.0
    rig.run(30)
    rig.level = 12.0
    rig.run(60)
    assert set(rig.state.values()) == {EcuState.RUN} and rig.ecu.setpoint_m == 10.0
    assert rig.ecu.counters.rejected == {} and rig.ecu.level_m == 12.0


def test_setpoint_timeout_degrades_and_holds_then_recovers_after_5_frames():
    """Last setpoint at 100 ms; timeout 5 x 100 ms: DEGRADED from 601 ms, the PID still on
    the held setpoint; frames again from 1000 ms: RUN with the 5th, at 1400 ms."""
    timeout_ms = 5 * SETPOINT_CYCLE_MS
    rig = Rig()
    rig.run(100)
    rig.setpoint = None
    rig.run(999)
    assert rig.state[100 + timeout_ms] is EcuState.RUN
    assert rig.state[101 + timeout_ms] is EcuState.DEGRADED
    assert rig.voltage[999] > 0 and rig.ecu.setpoint_m == 1.0
    assert _faults(rig.status[610]) == {"FaultSetpointTimeout"}
    rig.setpoint = (1.0, Mode.AUTO)
    rig.run(1500)
    assert rig.state[1399] is EcuState.DEGRADED and rig.state[1400] is EcuState.RUN


def test_only_the_frames_the_dbc_says_the_ecu_receives_are_used():
    """Extended ids, remote frames, the ECU's own MotorVoltage id and unknown ids are ignored
    and counted, whatever they carry."""
    rig = Rig()
    rig.run(10)
    level = rig.level_frame(0.011, 2.9)
    ext = can.Message(arbitration_id=level.arbitration_id, is_extended_id=True, data=level.data)
    remote = can.Message(arbitration_id=0x110, is_extended_id=False, is_remote_frame=True, dlc=8)
    own = _frame("MotorVoltage", 0.011, Voltage=100.0)
    other = can.Message(arbitration_id=0x7FF, is_extended_id=False, data=bytes(8))
    rig.inject(ext, remote, own, other)
    rig.run(20)
    assert rig.ecu.counters.ignored_frames == 4
    assert rig.ecu.level_m == 0.5 and set(rig.state.values()) == {EcuState.RUN}
    # Every id the ECU uses is one whose signals list ECU as a receiver in the DBC.
    for frame_id, extended in rig.ecu.rx_ids:
        message = DB.get_message_by_frame_id(frame_id)
        assert message.is_extended_frame == extended
        assert any("ECU" in s.receivers for s in message.signals)


def test_a_dbc_that_does_not_route_the_setpoint_to_the_ecu_is_refused():
    head, block = DBC.read_text().split("BO_ 512 LevelSetpoint:", 1)
    block, tail = block.split("\n\n", 1)
    block = (block + "\n").replace(" ECU\n", " TESTER\n")  # every signal's receiver
    text = head + "BO_ 512 LevelSetpoint:" + block + "\n" + tail
    db = cantools.database.load_string(text, strict=True)
    with pytest.raises(ValueError, match="receives LevelSetpoint"):
        PumpEcu(db, EcuConfig(kp=1, ki=0, kd=0, phase_s=0.0))


def test_monitors_off_is_the_bare_ecu():
    rig = Rig(enabled=False)
    rig.run(100)
    rig.level = None
    rig.run(500)
    assert set(rig.state.values()) == {EcuState.RUN} and rig.voltage[500] != 0


@pytest.mark.parametrize(
    "field,value",
    [
        ("timeout_cycles", 0),
        ("recovery_frames", 1.5),
        ("level_timeout_s", -1.0),
        ("setpoint_timeout_s", math.nan),
        ("tank_height_m", 0.0),
        ("level_margin_m", -0.1),
        ("high_high_m", 3.5),
        ("high_high_m", 0.0),
        ("stuck_time_s", 0.0),
        ("stuck_fraction", 1.5),
        ("stuck_tolerance_m", -1e-6),
    ],
)
def test_bad_settings_name_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PumpEcu(
            pump_dbc.load(DBC), EcuConfig(**PID, monitors=MonitorConfig(**(TANK | {field: value})))
        )


@pytest.mark.slow
def test_a_scenario_with_a_high_high_level_stops_the_pump_there(tmp_path):
    """Open loop at 1 V fills the paper's tank towards 0.495 m; with high-high at 0.3 m the
    ECU (RUN from 0 s: the first level comes then) commands 0 V from the control cycle of the first
    level frame at or above 0.3 m, for
    good (latched); the level then never reaches what 1 V would have filled it to, and
    falls. The log's EcuStatus frames say FAILSAFE and FaultHighHigh; the run counts the
    trip once."""
    from hilbench.scenario import run_scenario

    s = scenario_1ms(
        "hh",
        [
            ("run.open_loop", True),
            ("ecu.period_s", 0.01),
            ("run.step_at_s", 0.0),
            ("run.duration_s", 8.0),
            ("ecu.monitors.tank_height_m", 1.0),
            ("ecu.monitors.high_high_m", 0.3),
        ],
    )
    r = run_scenario(s, tmp_path / "hh.log")
    frames = list(can.LogReader(str(r.log)))
    decoded = [
        (
            x.timestamp,
            DB.get_message_by_frame_id(x.arbitration_id).name,
            DB.decode_message(x.arbitration_id, x.data),
        )
        for x in frames
    ]
    trip = next(t for t, name, v in decoded if name == "TankLevel" and v["Level"] >= 0.3)
    volts = [(t, v["Voltage"]) for t, name, v in decoded if name == "MotorVoltage"]
    before = [v for t, v in volts if t < trip]
    assert before[-1] == 1.0 and set(before) <= {0.0, 1.0}  # 0 V only until the first level
    assert all(v == 0.0 for t, v in volts if t >= trip)
    assert max(r.level_m) < 0.4 and r.level_m[-1] < 0.3
    assert r.ecu["faults"] == {"HIGH_HIGH": 1}
    states = [v for _, name, v in decoded if name == "EcuStatus"]
    assert str(states[-1]["State"]) == "FAILSAFE" and states[-1]["FaultHighHigh"] == 1
    assert {str(x["State"]) for x in states} == {"RUN", "FAILSAFE"}  # a level came at 0 s


def test_a_scenario_with_a_slow_level_sensor_gets_a_matching_timeout(tmp_path):
    """Level every 60 ms (slower than the DBC's 10 ms, so 5 DBC cycles = 50 ms would time
    out between any two frames): the scenario gives the ECU 5 x 60 ms, and nothing trips;
    an explicit 40 ms timeout trips (checked on the 10 ms grid: a 60 ms gap is 50 ms old at
    the cycle before the next frame)."""
    from hilbench.errors import ConfigError
    from hilbench.scenario import build_nodes, run_scenario

    s = scenario_1ms(
        "slow",
        [
            ("ecu.kp", 12),
            ("ecu.ki", 15),
            ("ecu.kd", 3),
            ("ecu.period_s", 0.01),
            ("sensors.level_period_s", 0.06),
            ("run.step_at_s", 0.1),
            ("run.duration_s", 1.0),
        ],
    )
    assert build_nodes(s).ecu.monitors.level_timeout_ns == 300_000_000
    assert run_scenario(s, tmp_path / "a.log").ecu["faults"] == {}
    tight = s.with_settings([("ecu.monitors.level_timeout_s", 0.04)])
    assert build_nodes(tight).ecu.monitors.level_timeout_ns == 40_000_000
    # FAILSAFE from 50 ms, never 5 good frames in a row: the tester's step never comes.
    with pytest.raises(ConfigError, match="never reached RUN"):
        run_scenario(tight, tmp_path / "b.log")


@pytest.mark.parametrize(
    "settings,model_tolerance_m",
    [
        ([], None),
        ([("ecu.monitors.enabled", False)], None),
        (
            [
                ("ecu.monitors.level_timeout_s", 0.5),
                ("ecu.monitors.tank_height_m", 3.0),
                ("ecu.monitors.high_high_m", 2.0),
            ],
            None,
        ),
        # a slow sensor: 5 of its periods, as build_nodes gives
        ([("sensors.level_period_s", 0.06)], None),
        (
            [
                ("sensors.speed_period_s", 0.03),
                ("plant.A", 0.7),
                ("plant.Rf", 0.4),
                ("plant.Kf", 1.3),
            ],
            0.15,
        ),
    ],
)
def test_the_ecu_process_gets_the_scenarios_fail_safe_settings(
    settings, model_tolerance_m, tmp_path, monkeypatch
):
    """``node_commands``' ECU command line, parsed as ``python -m firmware_sim`` parses it,
    builds the ECU ``build_nodes`` builds for the same scenario (a real-time run with node
    processes must not run another ECU than virtual time does). Both ways a real-time run
    starts it: safe (``run_realtime`` fills in the real-bus defaults first, the process
    would too) and ``unsafe_ideal_ecu`` (the scenario as it is: the process is told to keep
    it ideal, or it would fill in its own safe defaults)."""
    import argparse

    from firmware_sim import __main__ as ecu_main
    from hilbench.realtime import node_commands, safe_scenario
    from hilbench.scenario import build_nodes

    given = scenario_1ms("x", [("ecu.kp", 12), ("ecu.ki", 15), ("ecu.kd", 3), *settings])
    if model_tolerance_m is not None:
        given = given.with_model_check(model_tolerance_m)
    parser = argparse.ArgumentParser()
    parser.add_argument("--bus")
    parser.add_argument("--dbc", default=str(pump_dbc.DBC_PATH))
    ecu_main._arguments(parser)
    monkeypatch.setenv("HILBENCH_SECOC_KEY", "00" * 16)  # the harness gives the process a key
    for scenario, unsafe in ((safe_scenario(given), False), (given, True)):
        command = node_commands(
            scenario, "virtual", scenario_file=tmp_path / "nodes.toml", unsafe_ideal_ecu=unsafe
        )
        args = parser.parse_args(command["ecu"][3:])
        ecu = ecu_main._build(args, pump_dbc.load(args.dbc)).config
        harness = build_nodes(scenario).ecu.config
        assert ecu.limits_v == harness.limits_v, unsafe
        for key in (
            "enabled",
            "level_timeout_s",
            "tank_height_m",
            "high_high_m",
            "speed_timeout_s",
            "tank_model",
            "model_tolerance_m",
        ):
            assert getattr(ecu.monitors, key) == getattr(harness.monitors, key), (key, unsafe)


# -- the model check: the level against the tank model driven by the tachometer -----------
#: The paper's tank (A = 0.5 m^2, Rf = 0.5 s/m^2, Kf = 1 rad/m^3): tau = A Rf = 0.25 s, and a
#: speed omega holds the level at Rf / Kf x omega = omega / 2 m.
PAPER_TANK = TankModel(area_m2=0.5, outlet_s_per_m2=0.5, kf_rad_per_m3=1.0)
TAU_S = 0.25


def _model_rig(**config) -> Rig:
    rig = Rig(tank_model=PAPER_TANK, **config)
    rig.speed = 2.0  # steady level 1 m
    return rig


def _tank(h0: float, omega: float, t: float) -> float:
    """eq. (11) solved by hand for a constant omega from h0 at t = 0."""
    steady = 0.5 * omega
    return steady + (h0 - steady) * math.exp(-t / TAU_S)


def test_a_level_that_follows_the_tank_never_trips_the_model_check():
    """The tachometer sends a smoothly varying speed (2 + 1.5 sin(pi t) rad/s, as a motor with
    inertia does) and the level frames carry eq. (11)'s solution for it, integrated by
    scipy's solve_ivp to 1e-10 (the oracle): 3 s in RUN, no fault, and the largest residual
    is under 0.1 mm (the first-order hold between 10 ms samples; the Level signal rounds to
    1e-6 m)."""
    from scipy.integrate import solve_ivp

    def omega(t: float) -> float:
        return 2.0 + 1.5 * math.sin(math.pi * t)

    sol = solve_ivp(
        lambda t, h: [(0.5 * omega(t) - h[0]) / TAU_S],
        (0.0, 3.0),
        [0.2],
        dense_output=True,
        rtol=1e-10,
        atol=1e-12,
    )
    rig = _model_rig()

    def each(ms: int) -> None:
        rig.speed = omega(ms / 1000)
        rig.level = float(sol.sol(ms / 1000)[0])

    rig.run(3000, each)
    assert set(rig.state.values()) == {EcuState.RUN}
    assert rig.ecu.counters.faults == {}
    assert 0 < rig.ecu.counters.model_residual_max_m <= 1e-4


def test_a_frozen_level_latches_failsafe_when_the_model_has_moved_away():
    """The level frozen at 0.2 m while the tachometer says 2 rad/s (a steady 1 m). The
    model starts at the first level frame (0 ms: the speed of the same instant is taken
    first) and rises as 1 - 0.8 exp(-t / 0.25): the residual exceeds 0.2 m once
    1 - exp(...) > 0.25, i.e. after 0.25 ln(4/3) = 71.9 ms, so at the level frame of 80 ms;
    100 ms later (the model time) FAILSAFE at 0 V, latched: at 180 ms, not a cycle before."""
    t_over = TAU_S * math.log(4 / 3)
    first = math.ceil(t_over * 100) * 10  # the first level frame after it, ms
    assert first == 80
    rig = _model_rig()
    rig.level = 0.2
    rig.run(1000)
    trip = first + 100
    assert all(rig.state[ms] is EcuState.RUN for ms in range(10, trip))
    assert all(
        rig.state[ms] is EcuState.FAILSAFE and rig.voltage[ms] == 0.0 for ms in range(trip, 1001)
    )
    assert _faults(rig.status[trip]) == {"FaultLevelModel", "ResetNeeded"}
    assert rig.ecu.counters.faults == {"LEVEL_MODEL": 1}


def test_reset_clears_the_model_fault_and_restarts_the_model_from_the_level():
    """After the trip, a speed that holds the level where it is (0.4 rad/s: 0.2 m) and a
    RESET (the tester's frame of 500 ms): the fault clears there (RUN, mode STOP, then AUTO)
    and the model, started again from the level, never trips again."""
    rig = _model_rig()
    rig.level = 0.2
    rig.run(400)
    assert rig.state[400] is EcuState.FAILSAFE
    rig.speed = 0.4
    rig.setpoint = (0.0, Mode.RESET)
    rig.run(500)
    rig.setpoint = (1.0, Mode.AUTO)
    rig.run(2000)
    assert all(rig.state[ms] is EcuState.FAILSAFE for ms in range(190, 500))
    assert all(rig.state[ms] is EcuState.RUN for ms in range(500, 2001))
    assert _faults(rig.last_status()) == set()
    assert rig.ecu.counters.faults == {"LEVEL_MODEL": 1} and rig.ecu.counters.resets >= 1


def test_losing_the_tachometer_degrades_and_suspends_the_model_check():
    """Speed frames stop after 500 ms (timeout 5 x 10 ms): DEGRADED with FaultSpeedTimeout
    at 551 ms; the level is frozen meanwhile and nothing latches (no model to compare
    with). The speed is back at 1000 ms: RUN with the 5th good frame (1040 ms), the model
    starts again from the level (at the speed that holds it), and stays quiet."""
    rig = _model_rig()
    rig.speed = 0.4  # 0.2 m: the level below is consistent
    rig.level = 0.2
    rig.run(500)
    rig.speed = None
    rig.run(999)
    rig.speed = 0.4
    rig.run(2000)
    assert rig.state[550] is EcuState.RUN and rig.state[551] is EcuState.DEGRADED
    assert all(rig.state[ms] is EcuState.DEGRADED for ms in range(551, 1040))
    assert _faults(rig.status[600]) == {"FaultSpeedTimeout"}
    assert all(rig.state[ms] is EcuState.RUN for ms in range(1040, 2001))
    assert rig.ecu.counters.faults == {"SPEED_TIMEOUT": 1}


def test_a_level_that_comes_back_wrong_after_a_dropout_is_caught():
    """The model keeps running on the tachometer while the level is lost: a level that
    returns where the tank is passes (RUN after 5 frames), one that returns 0.5 m off
    latches FaultLevelModel 100 ms after it returns."""
    for offset, tripped in ((0.0, False), (0.5, True)):
        rig = _model_rig()
        rig.speed = 0.4
        rig.level = 0.2
        rig.run(300)
        rig.level = None
        rig.run(499)
        rig.level = 0.2 + offset
        rig.run(1000)
        assert rig.state[450] is EcuState.FAILSAFE
        assert (rig.state[1000] is EcuState.FAILSAFE) is tripped
        assert ("LEVEL_MODEL" in rig.ecu.counters.faults) is tripped
        if tripped:
            assert rig.state[599] is EcuState.FAILSAFE and _faults(rig.status[600]) >= {
                "FaultLevelModel"
            }


def test_without_a_tank_model_neither_check_exists():
    """The default ECU (no ``tank_model``): a frozen level under a running tachometer, then
    no tachometer at all, trip nothing (the stuck monitor needs a hard-driven pump)."""
    rig = Rig()
    rig.speed = 2.0
    rig.level = 0.2
    rig.run(500)
    rig.speed = None
    rig.run(1500)
    assert "LEVEL_MODEL" not in rig.ecu.counters.faults
    assert "SPEED_TIMEOUT" not in rig.ecu.counters.faults
    assert rig.ecu.counters.model_residual_max_m == 0.0


@pytest.mark.parametrize(
    "model,config,field",
    [
        ((0.0, 0.5, 1.0), {}, "area_m2"),
        ((0.5, math.nan, 1.0), {}, "outlet_s_per_m2"),
        ((0.5, 0.5, -1.0), {}, "kf_rad_per_m3"),
        ((0.5, 0.5, 1.0), {"model_tolerance_m": 0.0}, "model_tolerance_m"),
        ((0.5, 0.5, 1.0), {"model_time_s": math.inf}, "model_time_s"),
        (None, {"speed_timeout_s": -0.1}, "speed_timeout_s"),
    ],
)
def test_bad_model_settings_name_the_field(model, config, field):
    with pytest.raises(ValueError, match=f"^{field}: must be"):
        tank_model = None if model is None else TankModel(*model)
        monitors = MonitorConfig(tank_model=tank_model, **config)
        PumpEcu(pump_dbc.load(DBC), EcuConfig(kp=1.0, ki=0, kd=0, phase_s=0.0, monitors=monitors))


@pytest.mark.slow
@pytest.mark.parametrize(
    "settings",
    [
        [],  # the paper preset: 1 ms
        # an ECU slower than its sensors
        [("ecu.period_s", 0.02), ("wire.latency_s", 0.025), ("wire.bitrate", 500_000)],
        # the ECU is calibrated with the plant
        [("plant.A", 0.7), ("plant.Rf", 0.4), ("plant.Kf", 1.3)],
    ],
    ids=["paper", "20ms-behind-25ms", "other-plant"],
)
def test_the_model_check_stays_quiet_in_normal_runs(tmp_path, settings):
    """Every paper case through the real plant and wire with the model check at 0.2 m: no
    fault, and the largest residual within the 20 mm the fault matrix allows for the model's
    error (``tools/failsafe_normal_runs.py`` prints the rest: at most 8 mm without noise)."""
    from hilbench.fault_matrix import MODEL_ERROR_M
    from hilbench.paper import PAPER_CASES
    from hilbench.scenario import run_scenario

    for case in PAPER_CASES:
        gains = [(f"ecu.{k}", v) for k, v in case.gains_dict().items()]
        s = scenario_1ms(
            case.name,
            [("run.open_loop", case.open_loop), *gains, ("run.duration_s", 3.0), *settings],
        ).with_model_check(0.2)
        r = run_scenario(s, tmp_path / "run.log")
        assert r.ecu["faults"] == {}, case.name
        assert 0 < r.ecu["model_residual_max_m"] <= MODEL_ERROR_M, case.name
