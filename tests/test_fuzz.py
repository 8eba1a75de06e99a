"""Property-based tests (hypothesis): what arrives on the bus never breaks a node.

Any payload on any id, in any order, fed to the ECU and the plant at their deadlines: no
exception escapes ``step``, the ECU never commands a voltage outside its limits (decoded
from its MotorVoltage frames with cantools straight from the DBC, not with the ECU's own
codec), the plant's state stays finite. The PIDs (float and fixed point) never return NaN
or inf for finite inputs, extreme ones included.

Random bytes almost never carry a valid E2E CRC, so half the payloads on protected ids get
a correct one (computed with cantools' ``compute_profile2_crc``, an independent oracle):
those reach the decoder with every raw value the signal's bits can hold, beyond the DBC's
range included. Settings are derandomised with bounded example counts: the file runs in a
few seconds and fails the same way every time.
"""

from __future__ import annotations

import math

import can
import cantools
import pytest
from cantools.autosar import compute_profile2_crc
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import pump_dbc
from conftest import DBC
from firmware_sim import EcuConfig, MonitorConfig, PumpEcu, TankModel
from firmware_sim.fixed_pid import FixedPid
from firmware_sim.pid import DerivativeOn, Pid
from plant_sim.config import ActuatorConfig, SensorConfig
from plant_sim.node import PlantNode

DB = cantools.database.load_file(str(DBC), strict=True)
MSG = {m.name: m for m in DB.messages}
VOLTAGE = MSG["MotorVoltage"]
ECU_RX = [MSG[n] for n in ("TankLevel", "PumpSpeed", "LevelSetpoint")]
#: Ids the ECU does not receive: what the others send, and ids no DBC message has.
OTHER_IDS = [VOLTAGE.frame_id, MSG["EcuStatus"].frame_id, 0x000, 0x7FF, 0x111]

FUZZ = settings(
    max_examples=60, derandomize=True, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def test_classic_can_cannot_carry_more_than_8_bytes():
    """python-can's own check (``check=True``) refuses 9 bytes on a classic frame, so the
    nodes' inputs are 0-8 bytes on a classic bus; a bus may still hand over an unchecked
    longer one, which the properties below include."""
    can.Message(arbitration_id=0x110, data=bytes(8), check=True)
    with pytest.raises(ValueError):
        can.Message(arbitration_id=0x110, data=bytes(9), check=True)
    with pytest.raises(ValueError):
        can.Message(arbitration_id=0x110, data=bytes(9), is_fd=False, check=True)


def _with_crc(message: cantools.database.can.Message, raw: bytes) -> bytes:
    data = bytearray(raw)
    data[0] = compute_profile2_crc(bytes(data), message.dbc.attributes["E2EDataID"].value)
    return bytes(data)


@st.composite
def payloads(draw: st.DrawFn, messages: list) -> tuple[int, bool, bytes]:
    """(id, extended, data): an id of ``messages`` or not, any bytes, or a well-formed
    frame (right length, valid CRC where the message has one) with any raw contents."""
    kind = draw(st.sampled_from(["raw", "valid", "valid", "other", "extended"]))
    if kind == "other":
        return draw(st.sampled_from(OTHER_IDS)), False, draw(st.binary(max_size=8))
    if kind == "extended":
        return (
            draw(st.sampled_from([m.frame_id for m in messages])),
            True,
            draw(st.binary(max_size=8)),
        )
    message = draw(st.sampled_from(messages))
    if kind == "raw":
        return message.frame_id, False, draw(st.binary(max_size=draw(st.sampled_from([8, 12]))))
    raw = draw(st.binary(min_size=message.length, max_size=message.length))
    if "Crc" in {s.name for s in message.signals}:
        raw = _with_crc(message, raw)
    return message.frame_id, False, raw


def _msg(t: float, frame: tuple[int, bool, bytes]) -> can.Message:
    frame_id, extended, data = frame
    return can.Message(timestamp=t, arbitration_id=frame_id, is_extended_id=extended, data=data)


ECU_CONFIGS = st.sampled_from(
    [
        {},  # the DBC's voltage range
        {"limits_v": (-12.0, 24.0)},
        {
            "limits_v": (0.0, 24.0),
            "derivative_on": DerivativeOn.MEASUREMENT,
            "derivative_filter_s": 0.01,
        },
        {"limits_v": (-24.0, 24.0), "fixed_point": "Q16.16"},
        # every monitor armed, the model check included (any speed drives the tank model)
        {
            "limits_v": (0.0, 24.0),
            "monitors": MonitorConfig(
                tank_height_m=3.0,
                high_high_m=2.5,
                tank_model=TankModel(area_m2=0.5, outlet_s_per_m2=0.5, kf_rad_per_m3=1.0),
            ),
        },
    ]
)


@pytest.mark.slow
@FUZZ
@given(
    config=ECU_CONFIGS,
    cycles=st.lists(st.lists(payloads(ECU_RX), max_size=4), min_size=1, max_size=40),
)
def test_ecu_never_raises_and_never_commands_beyond_its_limits(config, cycles):
    ecu = PumpEcu(pump_dbc.load(DBC), EcuConfig(kp=12, ki=15, kd=3, period_s=0.001, **config))
    vmin, vmax = ecu.voltage_min_v, ecu.voltage_max_v
    previous = -1.0
    for frames in cycles:
        now = ecu.next_deadline()
        assert now > previous  # the deadlines, hence the timestamps, increase
        # Frames stamped between the last step and this one, in increasing order.
        inbox = [
            _msg(previous + (now - previous) * (k + 1) / (len(frames) + 1), f)
            for k, f in enumerate(frames)
        ]
        out = ecu.step(now, inbox)
        previous = now
        commands = [m for m in out if m.arbitration_id == VOLTAGE.frame_id]
        assert len(commands) == 1
        volts = VOLTAGE.decode(commands[0].data, decode_choices=False)["Voltage"]
        assert vmin - 1e-4 <= volts <= vmax + 1e-4  # one LSB (0.1 mV) of the DBC
        for m in out:  # every frame it sends is one of its own, well formed
            DB.decode_message(m.arbitration_id, m.data)


@pytest.mark.slow
@FUZZ
@given(
    cycles=st.lists(st.lists(payloads([VOLTAGE]), max_size=3), min_size=1, max_size=30),
    supply=st.sampled_from([None, (0.0, 24.0), (-12.0, 12.0)]),
)
def test_plant_never_raises_and_its_state_stays_finite(cycles, supply):
    plant = PlantNode(
        pump_dbc.load(DBC),
        sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
        actuator=ActuatorConfig(supply_v=supply),
    )
    previous = 0.0
    for frames in cycles:
        now = plant.next_deadline()
        inbox = [
            _msg(previous + (now - previous) * (k + 1) / (len(frames) + 1), f)
            for k, f in enumerate(frames)
        ]
        out = plant.step(now, inbox)
        previous = now
        assert all(math.isfinite(v) for v in plant.z)
        for m in out:
            values = DB.decode_message(m.arbitration_id, m.data, decode_choices=False)
            assert all(math.isfinite(v) for v in values.values())
    if supply is not None:
        assert supply[0] <= plant.u_v <= supply[1]


#: Finite floats up to a magnitude at which every product the PID forms (gain x error,
#: Kd x difference / dt) stays below the float range: 1e12 m at 1e9 gain over 1 ns is 1e30.
BIG = st.floats(min_value=-1e12, max_value=1e12, allow_nan=False)
GAIN = st.floats(min_value=-1e9, max_value=1e9, allow_nan=False)
DT = st.floats(min_value=1e-9, max_value=1e3)


def _pid_terms_finite(terms) -> bool:
    return all(
        math.isfinite(v)
        for v in (terms.p, terms.i, terms.d, terms.demand, terms.output, terms.error)
    )


@FUZZ
@given(
    kp=GAIN,
    ki=GAIN,
    kd=GAIN,
    tf=st.floats(min_value=0, max_value=10),
    on=st.sampled_from(list(DerivativeOn)),
    limits=st.sampled_from([(-math.inf, math.inf), (-24.0, 24.0), (0.0, 1e6)]),
    calls=st.lists(st.tuples(BIG, BIG, DT), min_size=1, max_size=30),
)
def test_float_pid_never_returns_nan_or_inf(kp, ki, kd, tf, on, limits, calls):
    pid = Pid(
        kp,
        ki,
        kd,
        derivative_on=on,
        derivative_filter_s=tf,
        output_min=limits[0],
        output_max=limits[1],
    )
    for setpoint, measurement, dt in calls:
        terms = pid.update(setpoint, measurement, dt)
        assert _pid_terms_finite(terms), terms
        assert limits[0] <= terms.output <= limits[1]


@FUZZ
@given(
    setpoint=st.floats(allow_nan=False, allow_infinity=False),
    measurement=st.floats(allow_nan=False, allow_infinity=False),
    limits=st.sampled_from([(-24.0, 24.0), (0.0, 1e6)]),
)
@example(setpoint=0.0, measurement=2.996155224770527e298, limits=(-24.0, 24.0))
def test_float_pid_output_is_finite_for_any_finite_input_with_finite_limits(
    setpoint, measurement, limits
):
    """The extreme end: errors up to the float range (1e308 - -1e308 overflows to inf). A
    bounded PID (the ECU's always is) must still answer within its limits, never NaN."""
    pid = Pid(12, 15, 3, output_min=limits[0], output_max=limits[1])
    for dt in (1e-3, 1e-9, 1e-3):
        terms = pid.update(setpoint, measurement, dt)
        assert _pid_terms_finite(terms), terms
        assert limits[0] <= terms.output <= limits[1], terms
        setpoint, measurement = measurement, setpoint  # the opposite extreme next


@FUZZ
@given(
    fmt=st.sampled_from(["Q16.16", "Q24.8", "Q8.24", "Q32.32"]),
    gains=st.tuples(st.floats(0, 100), st.floats(0, 100), st.floats(0, 10)),
    calls=st.lists(
        st.tuples(
            st.floats(allow_nan=False, allow_infinity=False),
            st.floats(allow_nan=False, allow_infinity=False),
        ),
        min_size=1,
        max_size=30,
    ),
)
@example(fmt="Q16.16", gains=(12.0, 15.0, 3.0), calls=[(1.7e308, -1.7e308), (-1.7e308, 1e308)])
def test_fixed_pid_never_returns_nan_or_inf(fmt, gains, calls):
    kp, ki, kd = gains
    try:
        pid = FixedPid(kp, ki, kd, fmt=fmt, dt_s=0.01, output_min=-24.0, output_max=24.0)
    except ValueError:  # a coefficient that does not fit the format: refused up front
        return
    for setpoint, measurement in calls:
        terms = pid.update(setpoint, measurement, 0.01)
        assert _pid_terms_finite(terms), terms
        assert -24.0 <= terms.output <= 24.0
