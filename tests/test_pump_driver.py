"""The pump driver's watchdog (``PlantNode(actuator=ActuatorConfig(timeout_s=...))``, off by
default): 0 V from exactly ``t_last + timeout`` when no accepted MotorVoltage frame comes.

Oracle: the paper's eqs. (4), (5), (11) written out here as ``dx/dt = A x + B V`` and held
exactly with scipy's ``expm`` of the augmented matrix (not the plant's own model or output);
the instants are hand-computed integer nanoseconds. Frames come from a sender's
``pump_dbc.FrameCodec`` (counter and CRC as the ECU makes them); a rejected frame is one of
them with its CRC byte flipped.
"""

from __future__ import annotations

import math

import can
import numpy as np
import pytest
from scipy.linalg import expm
from scipy.optimize import brentq

import plant_sim.__main__ as plant_main
import plant_sim.node
import pump_dbc
from conftest import DBC
from plant_sim import (
    ActuatorConfig,
    PlantNode,
    PumpTankParams,
    SensorConfig,
    TankConfig,
    voltage_timeout,
)

P = PumpTankParams()  # the paper's values
#: The paper's model, [i, omega, h]: L di/dt = V - R i - Ke omega (5),
#: J domega/dt = Kt i - b omega (4), A dh/dt = omega / Kf - h / Rf (11).
A = np.array(
    [
        [-P.R / P.L, -P.Ke / P.L, 0.0],
        [P.Kt / P.J, -P.b / P.J, 0.0],
        [0.0, 1.0 / (P.A * P.Kf), -1.0 / (P.A * P.Rf)],
    ]
)
B = np.array([1.0 / P.L, 0.0, 0.0])
NS = 1e-9


def hold(x, volts, d_s):
    """The state after holding ``volts`` for ``d_s`` seconds from ``x`` (exact ZOH)."""
    m = np.zeros((4, 4))
    m[:3, :3] = A
    m[:3, 3] = B
    return (expm(m * d_s) @ np.append(x, volts))[:3]


REST = np.zeros(3)


@pytest.fixture(scope="module")
def db():
    return pump_dbc.load(DBC)


class Ecu:
    """Makes MotorVoltage frames as the ECU does (its own alive counter and CRC)."""

    def __init__(self, db):
        self.codec = pump_dbc.FrameCodec(db, "MotorVoltage")

    def frame(self, volts, t_s, bad_crc=False):
        data = self.codec.encode({"Voltage": volts})
        if bad_crc:
            data[0] ^= 0xFF
        return can.Message(
            timestamp=t_s, arbitration_id=self.codec.frame_id, is_extended_id=False, data=data
        )


def plant(db, **kw):
    return PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01), **kw)


def stream(node, ecu, volts, start_ns, end_ns, period_ns=1_000_000, bad_crc=False):
    """One frame every ``period_ns`` from ``start_ns`` to ``end_ns`` inclusive, each stepped
    at its own instant (as the runtime would step the plant at the ECU's period)."""
    for t in range(start_ns, end_ns + 1, period_ns):
        node.step(t * NS, [ecu.frame(volts, t * NS, bad_crc)])


@pytest.mark.parametrize(
    "limits",
    [{}, {"tank": TankConfig(floor=True)}, {"tank": TankConfig(height_m=100.0)}],
    ids=["linear", "floor", "high-top"],
)
def test_the_driver_switches_off_at_t_last_plus_timeout_to_the_ns(db, limits):
    """5 V every 1 ms up to 0.2 s, then nothing; timeout 12.345678 ms: 0 V from exactly
    0.212345678 s. One ns before and at that instant the plant still holds 5 V (a frame at
    the very instant would be in time); one ns after, 0 V. The state at 0.5 s is the hold of
    5 V to 0.212345678 s then of 0 V, from rest. (A floor or a top that is never reached
    puts the plant on its limited path: the switch is at the same instant there.)"""
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(timeout_s=0.012345678), **limits)
    stream(node, ecu, 5.0, 0, 200_000_000)
    off_ns = 212_345_678
    node.step((off_ns - 1) * NS, [])
    assert node.u_v == 5.0 and node.counters.voltage_timeouts == 0
    node.step(off_ns * NS, [])
    assert node.u_v == 5.0 and node.counters.voltage_timeouts == 0
    node.step((off_ns + 1) * NS, [])
    assert node.u_v == 0.0
    assert node.counters.voltage_timeouts == 1
    assert node.counters.voltage_timeout_at_s == [0.212345678]
    node.step(0.5, [])
    expected = hold(hold(REST, 5.0, off_ns * NS), 0.0, 0.5 - off_ns * NS)
    np.testing.assert_allclose(node.x, expected, rtol=1e-10, atol=1e-12)
    # A switch 1 us off would be seen: the test can tell the instant.
    wrong = hold(hold(REST, 5.0, off_ns * NS + 1e-6), 0.0, 0.5 - off_ns * NS - 1e-6)
    assert np.max(np.abs(wrong - expected)) > 1e-7
    # Once off, it stays off and is not counted again without a new frame.
    node.step(3.0, [])
    assert node.counters.voltage_timeouts == 1 and node.counters.voltage_frames == 201


def test_the_switch_off_lands_between_probe_instants_exactly(db):
    """The probe (1 ms) sees the switch between two of its instants: the level samples
    before it are the 5 V hold's, the ones after the 0 V hold's from the switch instant."""
    rows = []
    node = plant(
        db,
        actuator=ActuatorConfig(timeout_s=0.0105),
        probe_period_s=0.001,
        probe=lambda t0, r: rows.extend(r.tolist()),
    )
    ecu = Ecu(db)
    node.step(0.0, [ecu.frame(2.0, 0.0)])
    node.step(0.05, [])
    x_off = hold(REST, 2.0, 0.0105)
    expected = [
        hold(REST, 2.0, k * 1e-3) if k <= 10 else hold(x_off, 0.0, k * 1e-3 - 0.0105)
        for k in range(51)
    ]
    np.testing.assert_allclose(np.array(rows), np.array(expected), rtol=1e-10, atol=1e-13)
    assert node.counters.voltage_timeout_at_s == [0.0105]


def test_a_rejected_frame_does_not_refresh_the_watchdog_and_a_good_one_recovers(db):
    """Good 4 V frames to 0.1 s, then frames with a wrong CRC (asking 9 V) every 1 ms to
    0.3 s: the watchdog (50 ms) switches off at 0.15 s regardless. A good 2 V frame at 0.3 s
    applies at once (until 0.35 s); the state at 0.4 s is the four holds chained."""
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(timeout_s=0.05))
    stream(node, ecu, 4.0, 0, 100_000_000)
    stream(node, ecu, 9.0, 101_000_000, 299_000_000, bad_crc=True)
    c = node.counters
    assert c.rejected == {"wrong_crc": 199}
    assert c.voltage_timeouts == 1 and c.voltage_timeout_at_s == [0.15]
    assert node.u_v == 0.0
    node.step(0.3, [ecu.frame(2.0, 0.3)])  # the 200th frame since: counter skips, accepted
    assert node.u_v == 2.0
    node.step(0.4, [])  # and off again 50 ms after that frame
    expected = hold(hold(hold(hold(REST, 4.0, 0.15), 0.0, 0.15), 2.0, 0.05), 0.0, 0.05)
    np.testing.assert_allclose(node.x, expected, rtol=1e-10, atol=1e-12)
    assert c.voltage_frames == 102 and c.voltage_timeout_at_s == [0.15, 0.35]


def test_counts_every_switch_off_and_arms_only_at_the_first_accepted_frame(db):
    """No frame for 1 s: nothing to switch off (the motor is at 0 V), no count. Then two
    bursts with gaps longer than the timeout (20 ms): two switch-offs, at each burst's last
    frame + 20 ms; a gap shorter than the timeout (15 ms) is not one."""
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(timeout_s=0.02))
    node.step(1.0, [])
    assert node.counters.voltage_timeouts == 0
    stream(node, ecu, 3.0, 1_000_000_000, 1_050_000_000, period_ns=5_000_000)
    stream(node, ecu, 3.0, 1_065_000_000, 1_100_000_000, period_ns=5_000_000)  # 15 ms gap
    node.step(1.2, [])
    stream(node, ecu, -1.0, 1_300_000_000, 1_310_000_000, period_ns=5_000_000)
    node.step(2.0, [])
    c = node.counters
    assert c.voltage_timeouts == 2
    assert c.voltage_timeout_at_s == [1.12, 1.33]
    x = hold(hold(REST, 3.0, 0.12), 0.0, 0.18)  # 0 V from 1.12 s to 1.3 s
    x = hold(hold(x, -1.0, 0.03), 0.0, 0.67)
    np.testing.assert_allclose(node.x, x, rtol=1e-10, atol=1e-12)


def test_a_late_frame_re_arms_from_the_instant_it_applies(db):
    """A frame whose timestamp lies before the plant's time applies at the plant's time (the
    voltage holds from then), so the watchdog counts from then too."""
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(timeout_s=0.01))
    node.step(0.1, [])
    node.step(0.1, [ecu.frame(1.0, 0.095)])
    node.step(0.2, [])
    assert node.counters.voltage_timeout_at_s == [0.11]


def test_with_a_supply_the_counters_stop_at_the_switch_off(db):
    """Supply 0-3 V, 5 V asked every 10 ms to 0.5 s, timeout 0.1 s: 3 V is applied (2 V cut)
    until 0.6 s, then 0 V (nothing cut). The supply counters hold 0.6 s of clipping and
    2 V x 0.6 s cut, however long the plant runs on; the state is 3 V then 0 V. A 1 V frame
    at 2 s recovers (within the supply: not clipped), until the watchdog again."""
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(supply_v=(0.0, 3.0), timeout_s=0.1))
    stream(node, ecu, 5.0, 0, 500_000_000, period_ns=10_000_000)
    node.step(1.5, [])
    c = node.counters
    assert c.voltage_timeout_at_s == [0.6]
    assert c.supply_clipped_frames == 51
    assert c.supply_clipped_s == pytest.approx(0.6, abs=1e-12)
    assert c.supply_cut_high_v_s == pytest.approx(2.0 * 0.6, abs=1e-9)
    assert c.supply_cut_low_v_s == 0.0
    np.testing.assert_allclose(node.x, hold(hold(REST, 3.0, 0.6), 0.0, 0.9), rtol=1e-10, atol=1e-12)
    assert node.commanded_v == 5.0  # what the last frame asked for; the driver is off
    node.step(2.0, [ecu.frame(1.0, 2.0)])
    assert node.u_v == 1.0
    node.step(2.5, [])  # and off again from 2.1 s
    assert c.voltage_timeout_at_s == [0.6, 2.1]
    assert c.supply_clipped_frames == 51 and c.supply_clipped_s == pytest.approx(0.6, abs=1e-12)
    x = hold(hold(hold(hold(REST, 3.0, 0.6), 0.0, 1.4), 1.0, 0.1), 0.0, 0.4)
    np.testing.assert_allclose(node.x, x, rtol=1e-10, atol=1e-12)


def test_a_full_tank_drains_from_the_switch_off_instant(db):
    """Tank top H = 0.5 m, 5 V (steady 2.475 m: the tank fills and spills) to 1 s, timeout
    0.1234567 s. The motor ignores h, so omega is the free hold's: 5 V from rest to 1.1234567
    s, then 0 V. The tank stays full while omega >= Kf H / Rf = 1 rad/s and spills until
    then; after that the level is the 0 V hold from [i, omega, H] at that instant."""
    H, t_off = 0.5, 1.1234567
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(timeout_s=0.1234567), tank=TankConfig(height_m=H))
    stream(node, ecu, 5.0, 0, 1_000_000_000, period_ns=10_000_000)
    node.step(3.0, [])
    x_off = hold(REST, 5.0, t_off)

    def free(t):  # the state without a top
        return hold(REST, 5.0, t) if t <= t_off else hold(x_off, 0.0, t - t_off)

    t_full = brentq(lambda t: free(t)[2] - H, 0.0, 1.0, xtol=1e-13)
    keep = P.Kf * H / P.Rf
    t_leave = brentq(lambda t: free(t)[1] - keep, t_off, 3.0, xtol=1e-13)
    assert t_full < t_off < t_leave  # full at the switch, and for a while after it
    at_leave = free(t_leave)
    at_leave[2] = H
    expected = hold(at_leave, 0.0, 3.0 - t_leave)
    np.testing.assert_allclose(node.x, expected, rtol=1e-8, atol=1e-9)
    c = node.counters
    assert c.voltage_timeout_at_s == [t_off]
    assert c.overflow_s == pytest.approx(t_leave - t_full, abs=1e-8)
    spilled = sum(_quad_omega(free, t_full, t_leave)) / P.Kf - H * (t_leave - t_full) / P.Rf
    assert c.spilled_m3 == pytest.approx(spilled, rel=1e-7)


def _quad_omega(free, a, b):
    from scipy.integrate import quad

    # Split at the switch-off, where omega's derivative has a kink.
    mid = 1.1234567
    return [
        quad(lambda t: free(t)[1], lo, hi, epsabs=1e-12, limit=200)[0]
        for lo, hi in ((a, mid), (mid, b))
    ]


def test_the_watchdog_survives_a_plant_node_reboot(db):
    """The driver is hardware: a CAN-node restart at 0.12 s does not re-arm or clear it; it
    switches off at 0.1 + 0.05 s. After the reboot the node accepts a frame again (its
    counter check starts afresh) and the driver applies it."""
    ecu = Ecu(db)
    node = plant(db, actuator=ActuatorConfig(timeout_s=0.05))
    stream(node, ecu, 4.0, 0, 100_000_000)
    node.reboot(0.12)
    node.step(0.2, [])
    assert node.counters.voltage_timeout_at_s == [0.15] and node.u_v == 0.0
    node.step(0.3, [ecu.frame(2.0, 0.3)])
    assert node.u_v == 2.0
    node.step(0.4, [])
    assert node.counters.voltage_timeout_at_s == [0.15, 0.35]


def _run(db, timeout, supply=None):
    """A fixed frame stream (a varying voltage every 1 ms, a bad CRC at 42 ms, no frames
    from 150 to 450 ms, frames to 0.5 s, one more at 0.7 s) through a plant with a probe:
    every frame it sent, every probe row, the plant."""
    ecu = Ecu(db)
    rows = []
    node = PlantNode(
        db,
        sensors=SensorConfig(level_period_s=0.001, speed_period_s=0.002),
        probe_period_s=0.001,
        probe=lambda t0, r: rows.append((t0, r.copy())),
        actuator=ActuatorConfig(supply_v=supply, timeout_s=timeout),
    )
    out = []
    for k in range(500):
        t = k * 1e-3
        gap = 150 <= k < 450
        out += node.step(t, [] if gap else [ecu.frame(3 * math.sin(k / 9), t, k == 42)])
    out += node.step(0.75, [ecu.frame(1.0, 0.7)])
    out += node.step(1.0, [])
    frames = [(m.timestamp, m.arbitration_id, bytes(m.data)) for m in out]
    return frames, rows, node


@pytest.mark.parametrize("supply", [None, (-2.0, 2.0)])
def test_off_or_never_firing_the_outputs_are_identical(db, supply):
    """None (the default) and a timeout that never fires (1e6 s) give the same frames, byte
    for byte, the same probe rows and the same state; a timeout that fires (0.1 s, in the
    gap) does not (so the comparison can fail)."""
    frames_off, rows_off, off = _run(db, None, supply)
    frames_huge, rows_huge, huge = _run(db, 1e6, supply)
    assert frames_off == frames_huge
    assert len(rows_off) == len(rows_huge)
    for (t0, r0), (t1, r1) in zip(rows_off, rows_huge, strict=True):
        assert t0 == t1 and np.array_equal(r0, r1)
    assert np.array_equal(off.z, huge.z) and huge.counters.voltage_timeouts == 0
    assert off.counters == huge.counters
    frames_fired, _, fired = _run(db, 0.1, supply)
    assert fired.counters.voltage_timeout_at_s == [0.249, 0.599, 0.8]
    assert frames_fired != frames_off


@pytest.mark.parametrize("bad", [0, 0.0, -0.1, math.nan, math.inf, -math.inf, True, "1", 1e-12])
def test_bad_timeouts_raise_naming_the_setting(db, bad):
    with pytest.raises(ValueError, match="timeout_s"):
        ActuatorConfig(timeout_s=bad)
    with pytest.raises(ValueError, match="must be"):
        voltage_timeout(bad)


def test_the_cli_option_reaches_the_plant(monkeypatch):
    """``python -m plant_sim --voltage-timeout 0.05`` builds the plant with 0.05 s (the node
    is caught before a bus is opened; absent, the default None)."""
    seen = []

    def fake(db, **kw):
        seen.append(kw["actuator"].timeout_s)
        raise ValueError("caught")

    # The process's builder imports PlantNode from plant_sim.node when it builds (not at
    # import, so its --help needs no numpy): the fake goes there.
    monkeypatch.setattr(plant_sim.node, "PlantNode", fake)
    for argv in (["--voltage-timeout", "0.05"], []):
        with pytest.raises(SystemExit) as exit_:
            plant_main.main(["--bus", "virtual", *argv])
        assert exit_.value.code == 2
    assert seen == [0.05, None]
