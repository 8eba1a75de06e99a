"""The analytic prediction of a bench run's step response, for the linear cases.

With no quantisation worth the name (the default DBC's 1 um and 0.1 mV), no saturation and
no frame loss, the bench is a linear time-invariant sampled-data loop, and its step response
can be computed exactly instead of simulated frame by frame:

1. **Timing.** When does each level sample reach the ECU, and each voltage command the
   plant? ``loop_timing`` replays the nodes' send schedules (sensors at ``k * Ts``, the
   control task at ``phase + k * T``, status frames, the tester's cyclic and step frames)
   through the bench's own ``hilbench.wire.Wire`` (frame times, arbitration, latency),
   calling it exactly as ``hilbench.runtime.VirtualRuntime`` does, so the tie rules at
   equal instants are the runtime's: wire deliveries due at an instant come before any
   node steps, then the tester, the plant and the ECU step in that order, each seeing what
   the ones before it sent (no wire) or what the wire delivered so far; frames the wire
   delivers at the same instant after the steps (only a zero-time wire: no bitrate, no
   latency) are seen at the next step. No values are computed there, only instants. It
   yields the *age* of the sample each control cycle uses and the *actuation* delay from
   the control instant to the voltage taking effect at the plant; the prediction applies
   only when both are the same in every cycle after the step.
2. **The discrete loop** (``discrete_loop``) at the ECU period ``T``, by state augmentation:
   with the total delay ``tau = age + actuation = m T + f`` (``0 <= f < T``), over one period
   from a sampling instant the plant holds ``u[k-m-1]`` for ``f`` and ``u[k-m]`` for
   ``T - f``: ``x[k+1] = Phi(T) x[k] + Phi(T - f) Gamma(f) u[k-m-1] + Gamma(T - f) u[k-m]``
   (the modified z-transform's augmentation). The state is the plant's ``[i, omega, h]`` at
   the sampling instant, the ``m + 1`` voltages still to take effect, and the PID's integral,
   previous differentiated value and derivative-filter state, with the PID's difference
   equations exactly as ``firmware_sim.pid`` runs them (backward rectangle, backward
   difference, backward-Euler filter). ``Phi`` and ``Gamma`` come from
   ``plant_sim.PumpTankModel`` (the plant's own exact ZOH, to the nanosecond).
3. **Between samples** the level is evaluated exactly (matrix exponentials over the
   sub-intervals) on the bench's probe grid from the step instant, and the metrics come
   from the one metrics function, ``hilbench.metrics.step_metrics``, as for the bench.

``prediction_applies`` says, in one line, why a scenario is outside this (faults, jitter, loss,
non-commensurate periods, a wire whose contention makes the delay vary, output limits or a
supply that clip, another DBC, quantisation or fixed-point settings, ...).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import can
import numpy as np
from cantools.database.can import Message
from numpy.typing import NDArray

import pump_dbc
from firmware_sim import DerivativeOn
from plant_sim import PumpTankModel

from .errors import BenchError, ConfigError
from .metrics import StepMetrics, step_metrics_of_blocks
from .scenario import BenchNodes, Scenario, build_nodes
from .wire import Wire

__all__ = [
    "MAX_DELAY_PERIODS",
    "DiscreteLoop",
    "LoopTiming",
    "Prediction",
    "discrete_loop",
    "loop_timing",
    "predict",
    "predict_metrics",
    "prediction_applies",
]

#: The augmented state carries one held voltage per whole period of delay; beyond this many
#: the matrices grow past what is worth iterating (a 25 ms delay at a 10 us period).
MAX_DELAY_PERIODS = 400
#: Sampling instants ``DiscreteLoop.response`` computes in one product.
_BLOCK = 32


@dataclass(frozen=True)
class LoopTiming:
    """When things happen in the loop after the step (integer ns on the runtime's clock)."""

    step_ns: int  #: the tester's step frame (``RunResult.step_time_s``)
    first_control_ns: int  #: the first control cycle that uses the new setpoint
    period_ns: int  #: the ECU period
    age_ns: int  #: control instant minus the instant its level sample was taken
    actuation_ns: int  #: control instant to its voltage taking effect at the plant
    probe_period_ns: int
    end_ns: int  #: the plant's last instant in the run (its true level is probed up to it)

    @property
    def delay_ns(self) -> int:
        """Sensor-to-actuator delay: sampling instant to the voltage taking effect."""
        return self.age_ns + self.actuation_ns


@dataclass(frozen=True)
class DiscreteLoop:
    """The closed loop at the ECU's sampling instants: ``z[k+1] = a z[k] + b r``,
    level ``h[k] = c z[k]``, voltage ``u[k] = f z[k] + g r`` (``z[0] = 0``: at rest).

    ``z = [i, omega, h, u[k-1], ..., u[k-m-1], I, x_prev, D]`` with ``x_prev`` the previous
    differentiated value (the error, or minus the level) and ``D`` the derivative term."""

    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]
    f: NDArray[np.float64]
    g: float
    period_ns: int
    delay_ns: int

    @property
    def whole_periods(self) -> int:
        """``m``: whole periods in the delay."""
        return self.delay_ns // self.period_ns

    @property
    def fraction_ns(self) -> int:
        """``f``: what the delay has beyond whole periods."""
        return self.delay_ns % self.period_ns

    def spectral_radius(self) -> float:
        """Largest pole magnitude: below 1, the loop is stable."""
        return float(np.max(np.abs(np.linalg.eigvals(self.a))))

    def response(self, r: float, n: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``n`` sampling instants of the step to ``r``: the plant states ``(n, 3)`` at the
        sampling instants and the voltages ``(n,)`` computed there."""
        # In blocks of ``_BLOCK`` instants: from the state ``z[s]`` at a block's start,
        # ``z[s + j] = a^j z[s] + (a^(j-1) + ... + 1) b`` for every j of the block in one
        # product (a Python loop over single instants spent 13 us an instant in numpy's call
        # overhead; a tuner evaluates thousands of loops).
        size = len(self.a)
        block = min(_BLOCK, max(n, 1))
        powers = np.empty((block + 1, size, size))  # a^0 .. a^block
        sums = np.zeros((block + 1, size))  # (a^(j-1) + ... + 1) b r
        powers[0] = np.eye(size)
        for j in range(block):
            powers[j + 1] = self.a @ powers[j]
            sums[j + 1] = self.a @ sums[j] + self.b * r
        zs = np.empty((n, size))
        z = np.zeros(size)
        for s in range(0, n, block):
            m = min(block, n - s)
            zs[s : s + m] = powers[:m] @ z + sums[:m]
            z = powers[m] @ z + sums[m]
        return zs[:, :3].copy(), zs @ self.f + self.g * r


@dataclass
class Prediction:
    """The predicted run. Series are seconds after the step, like ``RunResult``'s; the
    level on the probe grid (``t``, ``level_m``) is computed when first asked for (the
    metrics are computed a block at a time: a run of hours is predicted in the memory of
    its ECU samples)."""

    scenario: Scenario
    metrics: StepMetrics
    timing: LoopTiming
    loop: DiscreteLoop = field(repr=False)
    states: NDArray[np.float64] = field(repr=False)  #: plant states at the sampling instants
    voltage_v: NDArray[np.float64] = field(repr=False)  #: the commands
    #: the probe grid's samples ``lo..hi-1`` as ``(t, level_m)``; ``probes`` of them
    read: Callable[[int, int], tuple[NDArray[np.float64], NDArray[np.float64]]] = field(repr=False)
    probes: int = field(repr=False)
    first_sample_ns: int = field(repr=False)  #: the first sample the new setpoint meets

    @cached_property
    def _series(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        t, level = self.read(0, self.probes)
        t.flags.writeable = level.flags.writeable = False  # shared through the cache
        return t, level

    @property
    def t(self) -> NDArray[np.float64]:
        """The bench's probe grid from the step."""
        return self._series[0]

    @property
    def level_m(self) -> NDArray[np.float64]:
        """The true level on ``t``."""
        return self._series[1]

    @cached_property
    def _sample_ns(self) -> NDArray[np.int64]:
        return self.first_sample_ns + np.arange(self.voltage_v.size, dtype=np.int64) * (
            self.timing.period_ns
        )

    @property
    def sample_t(self) -> NDArray[np.float64]:
        """The ECU's sampling instants used."""
        return _seconds(self._sample_ns - self.timing.step_ns)

    @property
    def sample_level_m(self) -> NDArray[np.float64]:
        """The level at the sampling instants."""
        return self.states[:, 2]

    @property
    def voltage_t(self) -> NDArray[np.float64]:
        """When each command takes effect."""
        return _seconds(self._sample_ns + self.timing.delay_ns - self.timing.step_ns)

    @property
    def step_time_s(self) -> float:
        return self.timing.step_ns * 1e-9

    @property
    def delay_s(self) -> float:
        """Sensor-to-actuator delay (sample age plus actuation)."""
        return self.timing.delay_ns * 1e-9


# -- 1. timing ------------------------------------------------------------------------------

_LEVEL, _SPEED, _VOLTAGE, _STATUS, _SETPOINT = range(5)


def loop_timing(scenario: Scenario) -> LoopTiming | str:
    """The loop's timing after the step, or a one-line reason why it is not a fixed delay."""
    try:
        nodes = build_nodes(scenario)
    except BenchError as err:
        return str(err)
    return _timing(scenario, nodes)


@dataclass
class _Deliveries:
    """The frames of a replay in flight and what their receivers know, as of the frames
    delivered so far (a node reads it when it steps, which is exactly what its inbox would
    have given it). Without a wire a frame is delivered when sent; with one it goes to the
    wire, its data the frame's index in ``sent``, and is delivered when the wire says."""

    wire: Wire | None
    ids: dict[int, Message]  #: frame kind -> the DBC message the wire times
    latest_level: int | None = None  #: sample instant of the newest level frame delivered
    setpoint_seen: bool | None = None  #: None: no setpoint frame yet; True: the step's value
    status_run: bool = False
    #: seq -> (kind, send ns, flag) of the frames on the wire, not yet delivered (each is
    #: forgotten once delivered: a run of hours keeps only what is in flight, and lost frames)
    sent: dict[int, tuple[int, int, bool]] = field(default_factory=dict)
    seq: int = 0  #: frames sent so far
    #: control instants (from the first that uses the step's setpoint) whose command has
    #: not taken effect yet
    awaiting: set[int] = field(default_factory=set)
    acts: set[int] = field(default_factory=set)  #: actuation delays seen (ns)

    def deliver(self, kind: int, at: int, flag: bool, t_ns: int) -> None:
        """A frame of ``kind`` sent at ``at`` reaches its receivers at ``t_ns``: record what
        it tells them."""
        if kind == _LEVEL:
            self.latest_level = at
        elif kind == _VOLTAGE:
            if at in self.awaiting:
                self.awaiting.discard(at)
                self.acts.add(t_ns - at)
        elif kind == _SETPOINT:
            self.setpoint_seen = flag
        elif kind == _STATUS:
            self.status_run = flag

    def send(self, kind: int, now: int, flag: bool = False, msg_def: Message | None = None) -> None:
        """A frame of ``kind`` sent at ``now`` (ns); ``msg_def`` names the message where the
        kind has several (the status frames)."""
        seq = self.seq
        self.seq += 1
        if self.wire is None:
            self.deliver(kind, now, flag, now)  # in the others' queues at once; order of
            return  # stepping does the rest
        self.sent[seq] = (kind, now, flag)
        m = msg_def if msg_def is not None else self.ids[kind]
        # The frame's id and length are what the wire times; its data carry our index.
        self.wire.submit(
            can.Message(
                arbitration_id=m.frame_id,
                is_extended_id=m.is_extended_frame,
                data=seq.to_bytes(8, "little")[: m.length],
            ),
            now,
        )

    def drain(self, now: int) -> None:
        """Deliver what the wire has delivered by ``now`` (ns), at the instants it did."""
        assert self.wire is not None
        for msg in self.wire.advance(now):
            kind, at, flag = self.sent.pop(int.from_bytes(msg.data, "little"))
            self.deliver(kind, at, flag, round(msg.timestamp * 1e9))


# The event loop mirrors ``VirtualRuntime.run`` and the nodes' schedules statement for
# statement (deliveries, then tester, plant and ECU, then deliveries): it reads best whole.
def _timing(scenario: Scenario, nodes: BenchNodes) -> LoopTiming | str:  # noqa: C901
    """Replay the nodes' send schedules through the wire, as the runtime steps them."""
    ecu, plant, tester = nodes.ecu, nodes.plant, nodes.tester
    db = nodes.db
    ids = {
        kind: db.get_message_by_name(name)
        for kind, name in (
            (_LEVEL, "TankLevel"),
            (_SPEED, "PumpSpeed"),
            (_VOLTAGE, "MotorVoltage"),
            (_SETPOINT, "LevelSetpoint"),
        )
    }
    status_msgs = [db.get_message_by_name(n) for n in ("EcuStatus", "EcuPidTerms1", "EcuPidTerms2")]
    wire = Wire(scenario.wire) if scenario.wire is not None else None

    period = ecu.period_ns
    phase = round(nodes.ecu.phase_s * 1e9)
    sensor_periods = (plant.level_period_ns, plant.speed_period_ns)
    sensor_due = [0, 0]
    ecu_due = phase
    status_due = phase
    tester_due = 0
    tester_last = -1
    step_ns: int | None = None

    rx = _Deliveries(wire, ids)  # what the receivers know, as of the frames delivered so far
    send, drain = rx.send, rx.drain
    ages: set[int] = set()  # control instant less its sample's instant, from the step on
    first_active: int | None = None  # first control cycle running the loop (PID or open loop)
    first_control: int | None = None
    plant_last = 0

    until_s = scenario.run.step_at_s + scenario.run.duration_s
    extended = False
    while True:
        tester_deadline = tester_due
        if step_ns is None and tester_last < tester.step_at_ns < tester_due:
            tester_deadline = tester.step_at_ns
        plant_deadline = min(sensor_due)
        now = min(tester_deadline, plant_deadline, ecu_due)
        if wire is not None:
            event = wire.next_event_ns()
            if event is not None and event < now:
                now = event
        if now * 1e-9 > until_s:
            if not extended and step_ns is not None and step_ns * 1e-9 > scenario.run.step_at_s:
                until_s = step_ns * 1e-9 + scenario.run.duration_s  # the run waits, so we do
                extended = True
                continue
            break
        if wire is not None:
            drain(now)
        if tester_deadline == now:
            due_now = now >= tester_due
            if step_ns is None and now >= tester.step_at_ns and rx.status_run:
                step_ns = now
                due_now = True
            if due_now:
                tester_due = now + tester.period_ns
                send(_SETPOINT, now, step_ns is not None)
            tester_last = now
        if plant_deadline == now:
            plant_last = now
            for k, kind in enumerate((_LEVEL, _SPEED)):
                if sensor_due[k] <= now:
                    send(kind, now)
                    sensor_due[k] += sensor_periods[k]
        if ecu_due == now:
            ecu_due += period
            latest_level = rx.latest_level
            active = latest_level is not None and rx.setpoint_seen is not None
            if active and first_active is None:
                first_active = now
            if active and rx.setpoint_seen and first_control is None:
                first_control = now
            if first_control is not None and latest_level is not None:
                ages.add(now - latest_level)
                rx.awaiting.add(now)  # the command sent now: when does it take effect?
            send(_VOLTAGE, now)
            if now >= status_due:
                for m in status_msgs:
                    send(_STATUS, now, latest_level is not None, m)
                status_due += ecu.status_period_ns
        if wire is not None:
            drain(now)

    if step_ns is None:
        return "the ECU never reached RUN, so no step was applied"
    return _fixed_delay(
        step_ns,
        first_active,
        first_control,
        ages,
        rx.acts,
        period_ns=period,
        plant_last_ns=plant_last,
        nodes=nodes,
    )


def _fixed_delay(
    step_ns: int,
    first_active_ns: int | None,
    first_control_ns: int | None,
    ages: set[int],
    acts: set[int],
    *,
    period_ns: int,
    plant_last_ns: int,
    nodes: BenchNodes,
) -> LoopTiming | str:
    """The replay's verdict: the loop's timing if, from the first control cycle that uses
    the step's setpoint (the loop at rest before it), every cycle has the same sample age
    and the same actuation delay; else a one-line reason."""
    plant = nodes.plant
    if first_control_ns is None:
        return "the new setpoint never reached the ECU within the run"
    if first_active_ns is None or first_active_ns >= first_control_ns:
        return (
            "the step reaches the ECU before its first closed-loop cycle (the loop is not at rest)"
        )
    if period_ns % plant.level_period_ns:
        return (
            f"the level period ({plant.level_period_ns * 1e-6:g} ms) does not divide the "
            f"ECU period ({period_ns * 1e-6:g} ms), so the sample's age varies"
        )
    if not acts:
        return "no command after the step took effect within the run"
    if len(ages) > 1 or len(acts) > 1:
        return (
            f"wire contention makes the delay vary (sample age {min(ages) / 1e3:g}-"
            f"{max(ages) / 1e3:g} us, actuation {min(acts) / 1e3:g}-{max(acts) / 1e3:g} us)"
        )
    return LoopTiming(
        step_ns=step_ns,
        first_control_ns=first_control_ns,
        period_ns=period_ns,
        age_ns=ages.pop(),
        actuation_ns=acts.pop(),
        probe_period_ns=plant.probe_period_ns,
        end_ns=plant_last_ns,
    )


# -- 2. the discrete loop -------------------------------------------------------------------


def discrete_loop(
    model: PumpTankModel,
    *,
    kp: float,
    ki: float,
    kd: float,
    period_ns: int,
    delay_ns: int = 0,
    derivative_on: DerivativeOn | str = DerivativeOn.ERROR,
    derivative_filter_s: float = 0.0,
    open_loop: bool = False,
) -> DiscreteLoop:
    """The closed loop's matrices at period ``period_ns`` with a sensor-to-actuator delay of
    ``delay_ns`` (any length, a fraction of a period included). ``open_loop``: the ECU's
    uncontrolled mode, ``u = r`` (1 V per m of setpoint)."""
    if period_ns <= 0 or delay_ns < 0:
        raise ValueError(f"need period_ns > 0 and delay_ns >= 0, got {period_ns}, {delay_ns}")
    m, frac = divmod(delay_ns, period_ns)
    n = 3 + (m + 1) + 3
    iu, ii, ip, idd = 3, 4 + m, 5 + m, 6 + m
    dt = period_ns * 1e-9
    hold = model.hold_matrix_ns
    phi = hold(period_ns)[:3, :3]
    c1 = hold(period_ns - frac)[:3, :3] @ hold(frac)[:3, 3]  # u[k-m-1], held for f
    c0 = hold(period_ns - frac)[:3, 3]  # u[k-m], held for T - f

    def unit(j: int) -> NDArray[np.float64]:
        row = np.zeros(n)
        row[j] = 1.0
        return row

    a = np.zeros((n, n))
    b = np.zeros(n)
    c = unit(2)
    if open_loop:
        f_row, g = np.zeros(n), 1.0
    else:
        e_row, e_r = -c, 1.0  # e = r - h
        if DerivativeOn(derivative_on) is DerivativeOn.ERROR:
            x_row, x_r = e_row, e_r
        else:
            x_row, x_r = -c, 0.0
        tf = float(derivative_filter_s)
        d_row = (tf * unit(idd) + kd * (x_row - unit(ip))) / (tf + dt)
        d_r = kd * x_r / (tf + dt)
        i_row = unit(ii) + ki * dt * e_row
        i_r = ki * dt * e_r
        f_row = kp * e_row + i_row + d_row
        g = kp * e_r + i_r + d_r
        a[ii], b[ii] = i_row, i_r
        a[ip], b[ip] = x_row, x_r
        a[idd], b[idd] = d_row, d_r
    a[:3, :3] = phi
    a[:3, iu + m] += c1
    if m == 0:  # this period's own command takes effect within the period
        a[:3] += np.outer(c0, f_row)
        b[:3] += c0 * g
    else:
        a[:3, iu + m - 1] += c0
    a[iu], b[iu] = f_row, g  # u[k] joins the voltages still to take effect
    for j in range(1, m + 1):
        a[iu + j, iu + j - 1] = 1.0
    return DiscreteLoop(a=a, b=b, c=c, f=f_row, g=float(g), period_ns=period_ns, delay_ns=delay_ns)


# -- 3. between the samples, and the checks -------------------------------------------------


def _static_reason(scenario: Scenario) -> str | None:
    """What makes a scenario non-linear before anything is computed."""
    if scenario.faults:
        return "faults are injected"
    if scenario.run.setpoint_before_m != 0.0:
        return "the setpoint before the step is not 0 (the loop starts from rest at 0)"
    default_dbc = Path(pump_dbc.DBC_PATH).resolve()
    if scenario.dbc.file is not None and Path(scenario.dbc.file).resolve() != default_dbc:
        return "a DBC other than dbc/pump.dbc (its resolutions and ranges are not analysed)"
    w = scenario.wire
    if w is not None and w.jitter_s > 0:
        return "the wire has jitter"
    if w is not None and w.loss > 0:
        return "the wire loses frames"
    if scenario.dbc.resolutions:
        return "signal resolutions are overridden (quantisation)"
    if scenario.sensors.level.adc_bits is not None:
        return "the level sensor has an ADC (quantisation)"
    if scenario.sensors.level.noise_m:
        return "the level sensor has noise"
    if scenario.ecu.fixed_point is not None:
        return f"the PID runs in fixed point ({scenario.ecu.fixed_point})"
    return None


def _limit_reason(
    scenario: Scenario,
    nodes: BenchNodes,
    u: NDArray[np.float64],
    h: NDArray[np.float64],
    loop: DiscreteLoop,
) -> str | None:
    """Would the linear response clip anywhere the bench would clip it?"""
    lo, hi = float(np.min(u, initial=0.0)), float(np.max(u, initial=0.0))
    radius = loop.spectral_radius()
    unstable = f"; the loop is unstable, pole radius {radius:.3f}" if radius >= 1 else ""
    vmin, vmax = nodes.ecu.voltage_min_v, nodes.ecu.voltage_max_v
    if lo < vmin or hi > vmax:
        return (
            f"the ECU's output limits [{vmin:g}, {vmax:g}] V clip (the linear loop asks "
            f"for {lo:.4g} to {hi:.4g} V{unstable})"
        )
    supply = scenario.actuator.supply_v
    if supply is not None and (lo < supply[0] or hi > supply[1]):
        return (
            f"a {supply[0]:g}-{supply[1]:g} V supply clips (the linear loop asks for "
            f"{lo:.4g} to {hi:.4g} V{unstable})"
        )
    top = scenario.tank.height_m
    if top is not None and np.max(h, initial=0.0) > top:
        return (
            f"the tank overflows at {top:g} m (the linear level peaks at "
            f"{np.max(h):.4g} m{unstable})"
        )
    if scenario.tank.floor and np.min(h, initial=0.0) < 0:
        return f"the tank runs empty (the linear level falls to {np.min(h):.4g} m{unstable})"
    low, high = pump_dbc.FrameCodec(nodes.db, "TankLevel").limits["Level"]
    if np.min(h, initial=0.0) < low or np.max(h, initial=0.0) > high:
        return f"the level leaves the sensor's range [{low:g}, {high:g}] m{unstable}"
    return None


def _level_between(
    model: PumpTankModel,
    loop: DiscreteLoop,
    s0_ns: int,
    xs: NDArray[np.float64],
    us: NDArray[np.float64],
    probes_ns: NDArray[np.int64],
) -> NDArray[np.float64]:
    """The level at ``probes_ns`` from the sampled states ``xs`` (at ``s0 + k T``) and the
    commands ``us``: over a period from a sample the plant holds ``u[k-m-1]`` for ``f``,
    then ``u[k-m]``; each probe is one matrix exponential from its sample (or two)."""
    period, m, frac = loop.period_ns, loop.whole_periods, loop.fraction_ns
    out = np.zeros(probes_ns.size)
    rel = probes_ns - s0_ns
    ok = rel >= 0  # before the first sample nothing has moved yet
    k = rel[ok] // period
    d = rel[ok] - k * period

    def held(j: NDArray[np.int64]) -> NDArray[np.float64]:
        return np.where(j >= 0, us[np.clip(j, 0, None)], 0.0)

    z = np.column_stack([xs[k], held(k - m - 1)])
    late = d >= frac
    if frac and np.any(late):  # the second piece starts from the state at s_k + f
        z[late] = z[late] @ model.hold_matrix_ns(frac).T
        z[late, 3] = held(k[late] - m)
    elif not frac:
        z[:, 3] = held(k - m)
    d = np.where(late, d - frac, d)
    level = np.empty(d.size)
    for dd in np.unique(d):
        sel = d == dd
        level[sel] = z[sel] @ model.hold_matrix_ns(int(dd))[2]
    out[ok] = level
    return out


def _seconds(ns: NDArray[np.int64]) -> NDArray[np.float64]:
    return np.asarray(ns * 1e-9, dtype=np.float64)


@dataclass(frozen=True)
class _Setup:
    """What a prediction needs that the gains do not change: the nodes (their periods, the
    ECU's limits, the DBC), the loop's timing, the setpoint as the ECU decodes it, and the
    probe grid (as a first index and a count: a run of hours keeps no array of it). A tuner
    asks for thousands of gains on one timing: this is computed once."""

    nodes: BenchNodes
    timing: LoopTiming
    r: float  #: the setpoint after the step, m, as the ECU decodes it from the frame
    first_probe: int  #: the first probe instant from the step, in probe periods
    count: int  #: the probe instants from the step


def _without_gains(scenario: Scenario) -> Scenario:
    """``scenario`` with the gains (and the name, which only labels it) set aside: the key
    of everything ``_setup`` computes."""
    ecu = dataclasses.replace(scenario.ecu, kp=0.0, ki=0.0, kd=0.0)
    return dataclasses.replace(scenario, name=None, ecu=ecu)


@lru_cache(maxsize=16)
def _setup(scenario: Scenario) -> _Setup | str:
    """The gain-independent part of a prediction of ``scenario`` (see ``_without_gains``),
    or the one-line reason it does not apply whatever the gains."""
    reason = _static_reason(scenario)
    if reason is not None:
        return reason
    try:
        nodes = build_nodes(scenario)
    except BenchError as err:
        return str(err)
    timing = _timing(scenario, nodes)
    if isinstance(timing, str):
        return timing
    if timing.delay_ns // timing.period_ns > MAX_DELAY_PERIODS:
        return (
            f"the delay is more than {MAX_DELAY_PERIODS} ECU periods "
            "(the augmented state would be too large)"
        )
    # The setpoint as the ECU decodes it from the frame (0.1 mm steps in pump.dbc); the mode
    # is only there because the frame needs one.
    # (any key: only the setpoint's quantisation is wanted here)
    codec = pump_dbc.FrameCodec(nodes.db, "LevelSetpoint", key=pump_dbc.secoc.VIRTUAL_TIME_KEY)
    mode = min(int(k) for k in codec.message.get_signal_by_name("Mode").choices or {0: ""})
    frame = codec.encode({"Setpoint": scenario.run.setpoint_m, "Mode": mode})
    r = float(codec.decode(frame)["Setpoint"])
    probe = timing.probe_period_ns
    first_probe = -(-timing.step_ns // probe)
    count = timing.end_ns // probe + 1 - first_probe
    if count < 2:
        return "the run is too short for a step response"
    return _Setup(nodes=nodes, timing=timing, r=r, first_probe=first_probe, count=count)


@lru_cache(maxsize=16)
def _attempt(scenario: Scenario) -> Prediction | str:
    setup = _setup(_without_gains(scenario))
    if isinstance(setup, str):
        return setup
    nodes, timing, r = setup.nodes, setup.timing, setup.r
    first_probe, count = setup.first_probe, setup.count
    period, probe = timing.period_ns, timing.probe_period_ns
    model = nodes.plant.model
    e = scenario.ecu
    loop = discrete_loop(
        model,
        kp=e.kp,
        ki=e.ki,
        kd=e.kd,
        period_ns=period,
        delay_ns=timing.delay_ns,
        derivative_on=e.derivative_on,
        derivative_filter_s=e.derivative_filter_s,
        open_loop=scenario.run.open_loop,
    )
    s0 = timing.first_control_ns - timing.age_ns  # the first sample the new setpoint meets
    n = int(((first_probe + count - 1) * probe - s0) // period) + 1
    # Huge gains (--kp 1e300) grow the state past the floats: no prediction, said once
    # in the reason, rather than numpy's overflow warnings on stderr.
    with np.errstate(over="ignore", invalid="ignore"):
        xs, us = loop.response(r, n)
    if not (np.isfinite(xs).all() and np.isfinite(us).all()):
        return "the loop's response overflows a float (its gains are too large)"
    reason = _limit_reason(scenario, nodes, us, xs[:, 2], loop)
    if reason is not None:
        return reason
    if scenario.run.open_loop:
        vmin, vmax = nodes.ecu.voltage_min_v, nodes.ecu.voltage_max_v
        if not vmin <= r <= vmax:
            return f"the open-loop voltage {r:g} V is outside the ECU's limits"
    for value in (xs, us):
        value.flags.writeable = False  # shared through the cache

    def read(lo: int, hi: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        probes = np.arange(first_probe + lo, first_probe + hi, dtype=np.int64) * probe
        return _seconds(probes - timing.step_ns), _level_between(model, loop, s0, xs, us, probes)

    return Prediction(
        scenario=scenario,
        metrics=step_metrics_of_blocks(count, read, t0=0.0),
        timing=timing,
        loop=loop,
        states=xs,
        voltage_v=us,
        read=read,
        probes=count,
        first_sample_ns=s0,
    )


def prediction_applies(scenario: Scenario) -> str | None:
    """``None`` if the linear analysis gives this run exactly, else a one-line reason."""
    result = _attempt(scenario)
    return result if isinstance(result, str) else None


def predict(scenario: Scenario) -> Prediction:
    """The predicted run; ``ConfigError`` (one line, with the reason) where it does not apply."""
    result = _attempt(scenario)
    if isinstance(result, str):
        raise ConfigError(f"{scenario.label}: no linear prediction: {result}")
    return result


def predict_metrics(scenario: Scenario) -> StepMetrics | None:
    """The predicted metrics, or ``None`` where the prediction does not apply: the
    ``predictor`` a sweep takes."""
    result = _attempt(scenario)
    return None if isinstance(result, str) else result.metrics
