"""Three example tests of the ``bench`` fixture, as a user would write them.

The docs' regression how-to (docs/howto/regression.md) includes everything between the two
marker comments, and the README shows the first test as written here
(``tests/test_bench_fixture.py`` checks both); the fixture comes from the installed plugin
(entry point ``pytest11``), not from a conftest.
"""

# bench-examples:begin
import pytest

from hilbench.metrics import PAPER_CRITERIA
from hilbench.testing import PAPER_TIMING


def test_step_meets_the_paper_criteria(bench):
    bench.start(settings=PAPER_TIMING)  # the paper's PID 12/15/3, ECU and sensors at 1 ms
    bench.advance(0.5)
    bench.set_setpoint(1.0)
    bench.advance(10.0)  # 10 simulated seconds: about half a second of wall time
    m = bench.metrics()  # the plant's true level, from the step on
    assert PAPER_CRITERIA.check(m, 1.0) == {
        "settling_time_s": True,
        "overshoot_pct": True,
        "steady_state_error": True,
    }
    assert m.overshoot_pct < 5.0 and m.settling_time_s < 2.0


def test_ecu_fails_safe_when_the_level_frame_stops(bench):
    bench.start(
        faults=["drop:TankLevel@2-"],  # no TankLevel frame from t = 2 s on
        settings={"ecu.phase_s": 0.0},
    )  # the ECU's task at the sample
    bench.set_setpoint(1.0)
    bench.advance(2.0)
    assert bench.state == "RUN"
    # The last level frame came at 1.99 s; the ECU's deadline is 5 level cycles (50 ms),
    # seen at its next control cycle (10 ms): FAILSAFE by 2.05 s, and 0 V in that cycle.
    status = bench.expect("EcuStatus", within=0.1, State="FAILSAFE", FaultLevelTimeout=1)
    assert status.t <= 1.99 + 0.05 + 0.01 + 1e-9
    assert bench.signal("MotorVoltage.Voltage") == 0.0
    bench.advance(1.0)
    assert bench.state == "FAILSAFE" and bench.signal("MotorVoltage.Voltage") == 0.0


def test_setpoint_step_does_not_kick_the_derivative_on_measurement(bench):
    # PID 12/15/3 at 10 ms, the tank at rest at 0 m, a 1 m step at t = 1 s. The command
    # at the step is Kp e + Ki e T + D = 12 + 0.15 + D V, D being Kd/T times the change of
    # what is differentiated: the error, which jumps 1 m (D = 3 / 0.01 = 300 V), or minus
    # the level, which has not moved (D = 0 V).
    kick = {}
    for derivative_on in ("error", "measurement"):
        bench.start(settings={"ecu.derivative_on": derivative_on, "ecu.phase_s": 0.0})
        bench.advance(1.0)
        bench.set_setpoint(1.0)
        voltage = bench.expect("MotorVoltage", within=0.0)  # the ECU's cycle at the step
        kick[derivative_on] = (voltage["Voltage"], bench.signal("EcuPidTerms2.DTerm"))
    assert kick["error"][0] == pytest.approx(312.15, abs=1e-4)  # 0.1 mV: the DBC's step
    assert kick["error"][1] == pytest.approx(300.0, rel=1e-6)  # DTerm is a float32
    assert kick["measurement"][0] == pytest.approx(12.15, abs=1e-4)
    assert kick["measurement"][1] == 0.0


# bench-examples:end
