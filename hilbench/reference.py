"""The continuous-time reference: the paper's transfer functions, as MATLAB would step them.

eq. (8) ``Pm(s) = Kt / (J L s^2 + (J R + b L) s + R b + Kt Ke)``,
eq. (13) ``G(s) = Rf / (Kf + s Kf Rf A)``, eq. (10) ``C(s) = Kp + Ki / s + Kd s``,
eq. (14) ``F = C Pm G`` and eq. (15) ``Gsys = F / (1 + F)``. The open loop is ``Pm G``.
"""

from __future__ import annotations

import numpy as np

from plant_sim import PumpTankParams

from .metrics import StepMetrics, step_metrics

__all__ = ["reference_metrics", "reference_response", "transfer_function"]

#: Time grid for the reference: fine enough that interpolated metrics match the paper's
#: printed precision with margin (0.1 ms over 20 s).
REFERENCE_DT_S = 1e-4
REFERENCE_SPAN_S = 20.0


def transfer_function(
    kp: float,
    ki: float,
    kd: float,
    *,
    open_loop: bool = False,
    params: PumpTankParams | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(num, den)`` of the closed loop eq. (15), or of ``Pm G`` if ``open_loop``."""
    p = params or PumpTankParams()
    pm_num, pm_den = [p.Kt], [p.J * p.L, p.J * p.R + p.b * p.L, p.R * p.b + p.Kt * p.Ke]  # eq. (8)
    g_num, g_den = [p.Rf], [p.Kf * p.Rf * p.A, p.Kf]  # eq. (13)
    plant_num = np.polymul(pm_num, g_num)
    plant_den = np.polymul(pm_den, g_den)
    if open_loop:
        return plant_num, plant_den
    # eq. (10); with Ki = 0 the 1/s cancels and is left out, so no pole-zero pair sits at 0.
    c_num, c_den = ([kd, kp, ki], [1.0, 0.0]) if ki else ([kd, kp], [1.0])
    f_num = np.polymul(c_num, plant_num)  # eq. (14)
    f_den = np.polymul(c_den, plant_den)
    return np.trim_zeros(f_num, "f"), np.polyadd(f_den, f_num)  # eq. (15)


def reference_response(
    kp: float,
    ki: float,
    kd: float,
    t: np.ndarray,
    *,
    open_loop: bool = False,
    params: PumpTankParams | None = None,
) -> np.ndarray:
    """Unit-step response at the times ``t`` (seconds from the step), in closed form.

    The step response is the inverse Laplace transform of ``T(s) / s``; its partial
    fractions give ``y(t) = sum_i r_i exp(p_i t)``, evaluated on the whole grid at once
    (``scipy.signal.step`` would integrate sample by sample). The paper's loops have
    distinct poles; with repeated ones it falls back to ``scipy.signal.step``.
    """
    # Imported here: scipy.signal is about 50 MB of a process's memory, and only the
    # commands that compute the reference (``hilbench paper``) need it.
    from scipy import signal

    num, den = transfer_function(kp, ki, kd, open_loop=open_loop, params=params)
    t = np.asarray(t, dtype=float)
    residues, poles, direct = signal.residue(num, np.polymul(den, [1.0, 0.0]))
    if len(direct) or len(np.unique(np.round(poles, 9))) < len(poles):
        _, y = signal.step((num, den), T=t)
        return np.asarray(y)
    return np.real(np.exp(np.outer(t, poles)) @ residues)


def reference_metrics(
    kp: float,
    ki: float,
    kd: float,
    *,
    open_loop: bool = False,
    params: PumpTankParams | None = None,
) -> StepMetrics:
    """Table I's figures from the equations, with the exact final value (the DC gain)."""
    num, den = transfer_function(kp, ki, kd, open_loop=open_loop, params=params)
    t = np.arange(0.0, REFERENCE_SPAN_S + REFERENCE_DT_S / 2, REFERENCE_DT_S)
    y = reference_response(kp, ki, kd, t, open_loop=open_loop, params=params)
    dc_gain = float(num[-1] / den[-1])
    return step_metrics(t, y, y_initial=0.0, y_final=dc_gain)
