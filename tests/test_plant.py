"""Unit tests of plant_sim.model and plant_sim.node against the paper's equations and scipy.

Paper values: J = 0.01, b = 0.1, Kt = 0.1, Ke = 0.01, R = 1, L = 0.5, A = 0.5, Rf = 0.5, Kf = 1.
The oracle matrices below are written out from eqs. (4), (5), (11) in this file, not taken
from the model.
"""

from dataclasses import fields

import can
import numpy as np
import pytest
from scipy import linalg, signal

import pump_dbc
from plant_sim.config import SensorConfig
from plant_sim.model import PumpTankModel, PumpTankParams
from plant_sim.node import PlantNode

J, B, KT, KE, R, L, A, RF, KF = 0.01, 0.1, 0.1, 0.01, 1.0, 0.5, 0.5, 0.5, 1.0

# x = [i, omega, h], u = V
#   L di/dt = V - R i - Ke omega          (5)
#   J domega/dt = Kt i - b omega          (4)
#   A dh/dt = omega/Kf - h/Rf             (11)
A_PAPER = np.array(
    [
        [-R / L, -KE / L, 0.0],  # [-2, -0.02, 0]
        [KT / J, -B / J, 0.0],  # [10, -10, 0]
        [0.0, 1.0 / (A * KF), -1.0 / (A * RF)],  # [0, 2, -4]
    ]
)
B_PAPER = np.array([1.0 / L, 0.0, 0.0])  # [2, 0, 0]


def exact_step(x, u, d):
    """x(d) for constant u: Phi x + Gamma u, Phi = e^{Ad}, Gamma = int_0^d e^{As} ds B.

    Van Loan: expm([[A, B], [0, 0]] d) = [[Phi, Gamma], [0, 1]] (no cancellation at small d,
    unlike A^-1 (Phi - I) B).
    """
    m = np.zeros((4, 4))
    m[:3, :3] = A_PAPER
    m[:3, 3] = B_PAPER
    e = linalg.expm(m * d)
    return e[:3, :3] @ x + e[:3, 3] * u


@pytest.fixture(scope="module")
def db():
    return pump_dbc.load()


@pytest.fixture()
def model():
    return PumpTankModel()


def _trim(c):
    """Drop leading coefficients that are round-off (ss2tf leaves ~1e-16 there)."""
    c = np.atleast_1d(np.squeeze(np.asarray(c, dtype=float)))
    keep = np.abs(c) > 1e-12 * np.max(np.abs(c))
    return c[np.argmax(keep) :]


def _normalise(num, den):
    num, den = _trim(num), _trim(den)
    return num / den[0], den / den[0]


# ----------------------------------------------------------------------------- model


def test_matrices_match_paper(model):
    """a_matrix / b_vector equal the matrices written out from eqs. (4), (5), (11)."""
    np.testing.assert_allclose(model.a_matrix, A_PAPER, rtol=1e-15)
    np.testing.assert_allclose(model.b_vector, B_PAPER, rtol=1e-15)


def test_transfer_function_v_to_h_is_eq8_times_eq13(model):
    """ss2tf(V -> h) equals Pm(s) G(s) of eqs. (8) and (13), normalised coefficients."""
    num, den = signal.ss2tf(model.a_matrix, model.b_vector.reshape(3, 1), [[0, 0, 1]], [[0]])
    # eq. (8): Pm = Kt / (J L s^2 + (J R + b L) s + (R b + Kt Ke)) = 0.1 / (0.005 s^2 + 0.06 s +
    # 0.101)
    pm_num, pm_den = [KT], [J * L, J * R + B * L, R * B + KT * KE]
    np.testing.assert_allclose(pm_den, [0.005, 0.06, 0.101], rtol=1e-12)
    # eq. (13): G = Rf / (Kf + s Kf Rf A) = 0.5 / (0.25 s + 1)
    g_num, g_den = [RF], [KF * RF * A, KF]
    exp_num, exp_den = _normalise(np.polymul(pm_num, g_num), np.polymul(pm_den, g_den))
    got_num, got_den = _normalise(num, den)
    assert got_den.shape == (4,) and got_num.shape == (1,)
    np.testing.assert_allclose(got_den, exp_den, rtol=1e-10)
    np.testing.assert_allclose(got_num, exp_num, rtol=1e-10)


def test_transfer_function_v_to_omega_is_eq8(model):
    """ss2tf(V -> omega) equals Pm(s) of eq. (8)."""
    num, den = signal.ss2tf(model.a_matrix, model.b_vector.reshape(3, 1), [[0, 1, 0]], [[0]])
    got_num, got_den = _normalise(num, den)
    # The 3-state realisation gives 20 (s + 4) / (den(8) (s + 4)): the h pole
    # s = -1/(A Rf) = -4 cancels. Divide it out of both (remainders must vanish).
    got_num, rem_n = np.polydiv(got_num, [1.0, 1.0 / (A * RF)])
    got_den, rem_d = np.polydiv(got_den, [1.0, 1.0 / (A * RF)])
    np.testing.assert_allclose(rem_n, 0.0, atol=1e-9)
    np.testing.assert_allclose(rem_d, 0.0, atol=1e-9)
    exp_num, exp_den = _normalise([KT], [J * L, J * R + B * L, R * B + KT * KE])
    np.testing.assert_allclose(got_den, exp_den, rtol=1e-10)
    np.testing.assert_allclose(got_num, exp_num, rtol=1e-10)


def test_dc_gain(model):
    """Per volt: omega = Pm(0) = 0.1/(0.1 + 0.001) = 100/101; h = Pm(0) G(0) = 100/101 * 0.5.

    i = (V - Ke omega)/R = 1 - 0.01*100/101 = 100/101 as well.
    """
    h_per_volt = 0.1 / (0.1 + 0.001) * 0.5  # = 50/101 = 0.4950495049504950...
    assert h_per_volt == pytest.approx(0.49504950495049505, rel=1e-15)
    np.testing.assert_allclose(
        model.dc_gain, [100 / 101, 100 / 101, 0.49504950495049505], rtol=1e-12
    )


def test_advance_is_exact_zoh_against_lsim(model):
    """Piecewise-constant voltage with uneven holds vs scipy.signal.lsim(interp=False).

    lsim needs an even grid, so the holds are multiples of 0.1 ms and lsim runs on that grid;
    the model takes one advance() per hold. States compared at every switching instant.
    """
    holds = [0.0013, 0.004, 0.0005, 0.01, 0.0347, 0.2, 0.05, 0.0995]
    volts = [2.0, -1.5, 7.0, 0.25, 3.0, -4.0, 1.0, 0.0]
    grid = 1e-4
    steps = [round(h / grid) for h in holds]
    n = sum(steps)
    t = np.arange(n + 1) * grid
    u = np.concatenate([np.full(k, v) for k, v in zip(steps, volts)] + [[0.0]])
    x0 = np.array([0.1, -0.2, 0.05])
    sys = signal.StateSpace(A_PAPER, B_PAPER.reshape(3, 1), np.eye(3), np.zeros((3, 1)))
    _, _, xout = signal.lsim(sys, u, t, X0=x0, interp=False)

    x = x0.copy()
    k = 0
    for hold, v, m in zip(holds, volts, steps):
        x = model.advance(x, v, hold)
        k += m
        ref = xout[k]
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-12 * np.max(np.abs(ref)))
    assert np.max(np.abs(x)) > 0.1  # the comparison is not of near-zero states


def test_advance_matches_expm_oracle(model):
    """One advance against e^{Ad} x + A^-1(e^{Ad} - I) B u computed in this file."""
    x0 = np.array([0.3, 1.0, 0.2])
    np.testing.assert_allclose(
        model.advance(x0, 5.0, 0.0137), exact_step(x0, 5.0, 0.0137), rtol=1e-12
    )


def test_step_matrices_cached_to_the_nanosecond(model):
    """0.001 s and 0.001 + 1e-13 s round to the same ns: the very same cached hold matrix."""
    a = model.hold_matrix_ns(round(0.001 * 1e9))
    b = model.hold_matrix_ns(round((0.001 + 1e-13) * 1e9))
    assert a is b
    c = model.hold_matrix_ns(round((0.001 + 1e-9) * 1e9))  # one ns more: a different entry
    assert c is not a
    phi = linalg.expm(A_PAPER * 0.001)
    np.testing.assert_allclose(model.step_matrices(0.001)[0], phi, rtol=1e-12)
    np.testing.assert_allclose(a[:3, :3], phi, rtol=1e-12)
    np.testing.assert_array_equal(a[3], [0, 0, 0, 1])  # the held voltage stays held


def test_advance_two_halves_equal_one_whole(model):
    """advance(x, u, 0.002) == advance(advance(x, u, 0.001), u, 0.001) (semigroup property)."""
    x0 = np.array([0.5, -3.0, 0.7])
    whole = model.advance(x0, 4.0, 0.002)
    halves = model.advance(model.advance(x0, 4.0, 0.001), 4.0, 0.001)
    np.testing.assert_allclose(whole, halves, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("name", [f.name for f in fields(PumpTankParams)])
@pytest.mark.parametrize("value", [0.0, -1.0, float("nan")])
def test_params_reject_non_positive(name, value):
    """Every parameter must be > 0; the ValueError names the parameter."""
    with pytest.raises(ValueError, match=rf"\b{name}\b"):
        PumpTankParams(**{name: value})


def test_params_defaults_are_paper_values():
    """Defaults equal the paper's table."""
    p = PumpTankParams()
    assert p.to_dict() == {
        "J": 0.01,
        "b": 0.1,
        "Kt": 0.1,
        "Ke": 0.01,
        "R": 1.0,
        "L": 0.5,
        "A": 0.5,
        "Rf": 0.5,
        "Kf": 1.0,
    }


# ----------------------------------------------------------------------------- node


def voltage_frame(db, volts, t, codec=None):
    codec = codec or pump_dbc.FrameCodec(db, "MotorVoltage")
    return can.Message(
        timestamp=t,
        arbitration_id=codec.frame_id,
        is_extended_id=False,
        data=codec.encode({"Voltage": volts}),
    )


def test_node_sends_level_and_speed_at_t0(db):
    """At t = 0 with an empty inbox: one TankLevel (0x110) and one PumpSpeed (0x120) frame."""
    node = PlantNode(db)
    out = node.step(0.0, [])
    assert sorted(m.arbitration_id for m in out) == [0x110, 0x120]
    assert all(not m.is_extended_id and len(m.data) == 8 for m in out)
    assert all(m.timestamp == 0.0 for m in out)


def test_node_next_deadline_sequence(db):
    """Level every 10 ms, speed every 20 ms: deadlines 0, 0.01, 0.02, ...; speed on even ones."""
    node = PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.02))
    deadlines, ids = [], []
    for _ in range(8):
        t = node.next_deadline()
        deadlines.append(t)
        ids.append(sorted(m.arbitration_id for m in node.step(t, [])))
    np.testing.assert_allclose(deadlines, [0.01 * k for k in range(8)], rtol=0, atol=1e-12)
    both, level = [0x110, 0x120], [0x110]
    assert ids == [both, level] * 4


def test_node_applies_voltage_at_frame_timestamp(db):
    """2 V from t = 0.0035 (frame timestamp), 0 V before: state at 0.01 vs expm in this file."""
    node = PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01))
    node.step(0.0, [])
    node.step(0.01, [voltage_frame(db, 2.0, 0.0035)])
    x = exact_step(np.zeros(3), 0.0, 0.0035)  # stays 0
    x = exact_step(x, 2.0, 0.01 - 0.0035)
    np.testing.assert_allclose(node.x, x, rtol=1e-9)
    # Applied at 0 or at 0.01 would give a clearly different state:
    assert not np.allclose(node.x, exact_step(np.zeros(3), 2.0, 0.01), rtol=1e-3)
    assert node.u_v == pytest.approx(2.0, abs=1e-4)
    assert node.counters.voltage_frames == 1
    assert node.counters.rejected == {}


def test_node_rejects_corrupted_crc(db):
    """A voltage frame with a corrupted CRC byte is counted as wrong_crc and not applied."""
    node = PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01))
    node.step(0.0, [])
    msg = voltage_frame(db, 2.0, 0.0035)
    msg.data[0] ^= 0x5A
    node.step(0.01, [msg])
    assert node.counters.rejected == {"wrong_crc": 1}
    assert node.counters.voltage_frames == 0
    assert node.u_v == 0.0
    np.testing.assert_array_equal(node.x, np.zeros(3))


def test_node_ignores_unknown_ids(db):
    """Frames of ids the plant does not receive (and extended ids) are counted, not applied."""
    node = PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01))
    good = voltage_frame(db, 2.0, 0.001)
    other = can.Message(timestamp=0.001, arbitration_id=0x7FF, is_extended_id=False, data=good.data)
    ext = can.Message(
        timestamp=0.001, arbitration_id=good.arbitration_id, is_extended_id=True, data=good.data
    )
    node.step(0.0, [other, ext])
    assert node.counters.ignored_frames == 2
    assert node.counters.voltage_frames == 0
    assert node.counters.rejected == {}
    assert node.u_v == 0.0


def test_node_probe_every_instant_with_true_state(db):
    """probe_period 1 ms, 0..10 ms: every instant 0, 0.001, ..., 0.01 reported once, in
    order, with the exact state (batches may hold several instants)."""
    calls = []
    node = PlantNode(
        db,
        sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01),
        probe_period_s=0.001,
        probe=lambda t, x: calls.append((t, np.array(x, copy=True))),
    )
    node.step(0.0, [voltage_frame(db, 2.0, 0.0)])
    node.step(0.01, [])
    # Each batch starts where the last ended, one period per row.
    times = np.concatenate([c[0] + 0.001 * np.arange(len(c[1])) for c in calls])
    starts = [c[0] for c in calls]
    assert starts == sorted(starts)
    states = np.concatenate([c[1] for c in calls])
    np.testing.assert_allclose(times, [0.001 * k for k in range(11)], rtol=0, atol=1e-12)
    assert states.shape == (11, 3)
    for t, x in zip(times, states):
        np.testing.assert_allclose(x, exact_step(np.zeros(3), 2.0, t), rtol=1e-9, atol=1e-300)
    assert node.u_v == pytest.approx(2.0, abs=1e-4)


def test_probe_rows_stay_true_after_later_frames(db):
    """The probe keeps the plant's rows without copying: a later voltage frame (applied at
    the very instant of the last probe) must not change what was reported."""
    kept = []
    node = PlantNode(
        db,
        sensors=SensorConfig(level_period_s=0.001, speed_period_s=0.001),
        probe_period_s=0.001,
        probe=lambda t, rows: kept.append(rows),
    )
    codec = pump_dbc.FrameCodec(db, "MotorVoltage")  # one sender: counters 0, 1, ...
    node.step(0.0, [voltage_frame(db, 2.0, 0.0, codec)])
    node.step(0.001, [])
    before = [r.copy() for r in kept]
    node.step(0.002, [voltage_frame(db, -5.0, 0.001, codec)])
    assert node.counters.voltage_frames == 2
    for old, now in zip(before, kept):
        np.testing.assert_array_equal(old, now)


def test_a_late_step_skips_the_missed_samples_and_counts_them(db):
    """Sensors every 10 ms; stepped at 0, then only at 35 ms: one sample of each sensor goes
    out at 35 ms (for the one due at 10 ms), those due at 20 and 30 ms are skipped and
    counted (2 per sensor), and the schedule resumes at 40 ms."""
    node = PlantNode(db, sensors=SensorConfig(level_period_s=0.01, speed_period_s=0.01))
    assert len(node.step(0.0, [])) == 2
    assert node.counters.overruns == 0
    out = node.step(0.035, [])
    assert len(out) == 2 and node.counters.overruns == 4
    assert node.step(0.039, []) == [] and len(node.step(0.040, [])) == 2
