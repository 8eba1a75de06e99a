"""The paper's DC-motor pump and tank as a linear state-space model.

States ``x = [i, omega, h]``: armature current (A), shaft speed (rad/s), water level (m).
Input ``u = V``: armature voltage (V). Derived from

- eq. (4): ``J domega/dt + b omega = Kt i``
- eq. (5): ``L di/dt + R i = V - Ke omega``
- eqs. (1)-(3), (11): ``A dh/dt = q_in - q_o`` with ``q_in = omega / Kf`` and ``q_o = h / Rf``

whose transfer functions are eq. (8) (``V -> omega``) and eq. (13) (``omega -> h``).

The input is piecewise constant between CAN frames, so the model is advanced exactly with
the matrix exponential (zero-order hold), ``x(t + d) = Phi(d) x(t) + Gamma(d) u``; there is
no integration step to tune.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import expm

from nodekit.settings import positive, setting, validate

__all__ = ["PumpTankModel", "PumpTankParams"]


@dataclass(frozen=True)
class PumpTankParams:
    """Physical parameters, named after the paper's symbols; defaults are the paper's."""

    J: float = setting(0.01, "rotor moment of inertia, kg m^2", check=positive)
    b: float = setting(0.1, "viscous friction, N m s", check=positive)
    Kt: float = setting(0.1, "torque constant, N m / A", check=positive)
    Ke: float = setting(0.01, "back-emf constant, V s / rad", check=positive)
    R: float = setting(1.0, "armature resistance, ohm", check=positive)
    L: float = setting(0.5, "armature inductance, H", check=positive)
    A: float = setting(0.5, "tank cross-section, m^2", check=positive)
    Rf: float = setting(0.5, "outlet flow resistance, s / m^2", check=positive)
    Kf: float = setting(1.0, "speed to inflow constant of eq. (3), rad / m^3", check=positive)

    def __post_init__(self) -> None:
        validate(self)

    def to_dict(self) -> dict[str, float]:
        return asdict(self)


class PumpTankModel:
    """Continuous-time matrices and their exact discretisation, cached per step length."""

    def __init__(self, params: PumpTankParams | None = None) -> None:
        self.params = p = params or PumpTankParams()
        self.a_matrix: NDArray[np.float64] = np.array(
            [
                [-p.R / p.L, -p.Ke / p.L, 0.0],  # eq. (5)
                [p.Kt / p.J, -p.b / p.J, 0.0],  # eq. (4)
                [0.0, 1.0 / (p.A * p.Kf), -1.0 / (p.A * p.Rf)],  # eq. (11)
            ]
        )
        self.b_vector: NDArray[np.float64] = np.array([1.0 / p.L, 0.0, 0.0])
        #: ``hold_matrix_ns(d_ns)``: the 4x4 map of ``[i, omega, h, V]`` over a hold of
        #: ``d_ns`` nanoseconds (cached per length; treat the result as read-only).
        self.hold_matrix_ns = lru_cache(maxsize=1024)(self._discretise_ns)
        #: ``omega_integral_ns(d_ns)``: the row ``r`` with ``r @ [i, omega, h, V]`` the exact
        #: integral of omega (rad) over a hold of ``d_ns`` ns (cached; read-only): what a tank
        #: at its top spills is ``integral(omega) / Kf - H d / Rf``.
        self.omega_integral_ns = lru_cache(maxsize=256)(self._omega_integral_ns)

    @property
    def dc_gain(self) -> NDArray[np.float64]:
        """Steady state of ``x`` per volt: ``-A^-1 B``."""
        return np.asarray(-np.linalg.solve(self.a_matrix, self.b_vector), dtype=np.float64)

    def _discretise_ns(self, d_ns: int) -> NDArray[np.float64]:
        # expm of the augmented matrix [[A, B], [0, 0]] d is [[Phi, Gamma], [0, 1]]: it maps
        # [x; u] to [x(t + d); u] for a held u, in one product.
        m = np.zeros((4, 4))
        m[:3, :3] = self.a_matrix
        m[:3, 3] = self.b_vector
        return np.asarray(expm(m * (d_ns * 1e-9)), dtype=np.float64)

    def hold_matrix_uncached_ns(self, d_ns: int) -> NDArray[np.float64]:
        """``hold_matrix_ns`` without the cache: for the one-off lengths of a bisection (a
        tank reaching its top), which would only push the frame periods out of the cache."""
        return self._discretise_ns(d_ns)

    def _omega_integral_ns(self, d_ns: int) -> NDArray[np.float64]:
        # A fifth state W with dW/dt = omega: the last row of expm of the 5x5 matrix, over
        # the first four columns, maps [x; u] (with W(0) = 0) to W(d).
        m = np.zeros((5, 5))
        m[:3, :3] = self.a_matrix
        m[:3, 3] = self.b_vector
        m[4, 1] = 1.0
        return np.asarray(expm(m * (d_ns * 1e-9))[4, :4], dtype=np.float64)

    def step_matrices(self, d_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Phi, Gamma)`` for a hold of ``d_s`` seconds, resolved to the nanosecond."""
        e = self.hold_matrix_ns(round(d_s * 1e9))
        return e[:3, :3], e[:3, 3]

    def advance(self, x: NDArray[np.float64], u_v: float, d_s: float) -> NDArray[np.float64]:
        """State after holding voltage ``u_v`` for ``d_s`` seconds from state ``x``."""
        phi, gamma = self.step_matrices(d_s)
        return phi @ x + gamma * u_v
