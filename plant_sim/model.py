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

The tank's limits (a top H that overflows, a floor at 0 for an empty tank) are pure
functions of the model and the state (``hold_with_limits``): the motor ``[i, omega]`` never
depends on h, so each piece of a hold is the exact hold map, with h held at the limit while
the tank is full or empty, and the instants a limit is reached or left are found by
bisection on the hold map to the nanosecond (``first_crossing_ns``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

from nodekit.settings import positive, setting, validate

if TYPE_CHECKING:
    import numpy as np
    from numpy.typing import NDArray

# numpy and scipy are imported by the functions that compute: ``PumpTankParams`` is a
# section of the settings model, which every command's ``--help`` builds, and needs neither.

__all__ = [
    "EMPTY",
    "FREE",
    "FULL",
    "LimitedHold",
    "PumpTankModel",
    "PumpTankParams",
    "first_crossing_ns",
    "full_tank_speed",
    "hold_with_limits",
    "spilled_m3",
]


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
        import numpy as np
        from scipy.linalg import expm

        #: scipy's ``expm``, imported here, with the model, not at the first hold: a real-time
        #: plant's first step must not wait for scipy.
        self._expm = expm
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
        import numpy as np

        return np.asarray(-np.linalg.solve(self.a_matrix, self.b_vector), dtype=np.float64)

    def _discretise_ns(self, d_ns: int) -> NDArray[np.float64]:
        # expm of the augmented matrix [[A, B], [0, 0]] d is [[Phi, Gamma], [0, 1]]: it maps
        # [x; u] to [x(t + d); u] for a held u, in one product.
        import numpy as np

        m = np.zeros((4, 4))
        m[:3, :3] = self.a_matrix
        m[:3, 3] = self.b_vector
        return np.asarray(self._expm(m * (d_ns * 1e-9)), dtype=np.float64)

    def hold_matrix_uncached_ns(self, d_ns: int) -> NDArray[np.float64]:
        """``hold_matrix_ns`` without the cache: for the one-off lengths of a bisection (a
        tank reaching its top), which would only push the frame periods out of the cache."""
        return self._discretise_ns(d_ns)

    def _omega_integral_ns(self, d_ns: int) -> NDArray[np.float64]:
        # A fifth state W with dW/dt = omega: the last row of expm of the 5x5 matrix, over
        # the first four columns, maps [x; u] (with W(0) = 0) to W(d).
        import numpy as np

        m = np.zeros((5, 5))
        m[:3, :3] = self.a_matrix
        m[:3, 3] = self.b_vector
        m[4, 1] = 1.0
        return np.asarray(self._expm(m * (d_ns * 1e-9))[4, :4], dtype=np.float64)

    def step_matrices(self, d_s: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(Phi, Gamma)`` for a hold of ``d_s`` seconds, resolved to the nanosecond."""
        e = self.hold_matrix_ns(round(d_s * 1e9))
        return e[:3, :3], e[:3, 3]

    def advance(self, x: NDArray[np.float64], u_v: float, d_s: float) -> NDArray[np.float64]:
        """State after holding voltage ``u_v`` for ``d_s`` seconds from state ``x``."""
        phi, gamma = self.step_matrices(d_s)
        return phi @ x + gamma * u_v


# -- the tank's limits: a top that overflows, a floor for an empty tank ------------------------

#: The tank during a piece of a hold: its level free, held at the top (spilling) or held at
#: the floor (empty).
FREE, FULL, EMPTY = 0, 1, -1


def full_tank_speed(params: PumpTankParams, top_m: float) -> float:
    """The pump speed (rad/s) at and above which a tank at its top ``H`` stays full:
    ``omega = Kf H / Rf``, where the inflow ``omega / Kf`` (eq. (3)) meets the outflow at the
    top, ``H / Rf`` (eq. (2)), so that eq. (11) gives ``dh/dt >= 0`` at ``h = H``."""
    return params.Kf * top_m / params.Rf


def spilled_m3(params: PumpTankParams, omega_integral_rad: float, top_m: float, d_ns: int) -> float:
    """What a tank held at its top ``H`` for ``d_ns`` spills, m^3: the mass balance of eq. (1)
    with ``h = H``, ``integral(q_in - q_o) dt = integral(omega) / Kf - H d / Rf`` (eqs. (2),
    (3)); ``omega_integral_rad`` is ``integral(omega) dt`` over the hold."""
    return omega_integral_rad / params.Kf - top_m * d_ns * 1e-9 / params.Rf


def first_crossing_ns(
    hold: Callable[[int], NDArray[np.float64]],
    z0: NDArray[np.float64],
    d_ns: int,
    row: int,
    above: float | None,
    below: float | None,
) -> int:
    """The first ns in ``(0, d_ns]`` at which state ``row`` of ``hold(s) @ z0`` is above
    ``above`` (or below ``below``), by bisection; the caller saw it at ``d_ns`` and not at
    0. One crossing in the hold is assumed."""
    lo, hi = 0, d_ns
    while hi - lo > 1:
        mid = (lo + hi) // 2
        v = float(hold(mid)[row] @ z0)
        if (above is not None and v > above) or (below is not None and v < below):
            hi = mid
        else:
            lo = mid
    return hi


@dataclass(frozen=True)
class LimitedHold:
    """One piece of a hold with the tank's limits: it lasted ``d_ns`` with the tank ``during``
    (FREE, FULL or EMPTY), ended in state ``z`` (``[i, omega, h, V]``, a new array) with the
    tank ``after``, and spilled ``spilled_m3`` over the top (FULL only)."""

    z: NDArray[np.float64]
    d_ns: int
    during: int
    after: int
    spilled_m3: float = 0.0


def hold_with_limits(
    model: PumpTankModel,
    z0: NDArray[np.float64],
    d_ns: int,
    tank: int,
    top_m: float | None,
    floor: bool,
) -> LimitedHold:
    """The first piece of holding ``z0`` for ``d_ns`` with the tank ``tank`` (FREE, FULL,
    EMPTY), a top at ``top_m`` (None: none) and, with ``floor``, a floor at 0: up to the
    instant a limit is reached or left, or the whole hold. A free level follows eq. (11); a
    full tank stays at ``H`` while the speed is at least ``full_tank_speed`` and spills the
    excess (``spilled_m3``); an empty one stays at 0 while the pump stands or runs
    backwards (``omega <= 0``: the outflow ``h / Rf`` of eq. (2) is 0 there)."""
    z1 = model.hold_matrix_ns(d_ns) @ z0
    if tank == FREE:
        return _free_hold(model, z0, z1, d_ns, top_m, floor)
    if tank == FULL:
        assert top_m is not None
        return _full_hold(model, z0, z1, d_ns, top_m)
    exact = model.hold_matrix_uncached_ns  # (one-off lengths stay out of the cache)
    s = d_ns if z1[1] <= 0 else first_crossing_ns(exact, z0, d_ns, 1, 0.0, None)
    z = z1 if s == d_ns else exact(s) @ z0
    z[2] = 0.0
    return LimitedHold(z, s, EMPTY, EMPTY if s == d_ns else FREE)


def _free_hold(
    model: PumpTankModel,
    z0: NDArray[np.float64],
    z1: NDArray[np.float64],
    d_ns: int,
    top_m: float | None,
    floor: bool,
) -> LimitedHold:
    """``hold_with_limits`` of a free level, ``z1`` the state after the whole hold."""
    exact = model.hold_matrix_uncached_ns
    if top_m is not None and z1[2] > top_m:
        s, limit, after = first_crossing_ns(exact, z0, d_ns, 2, top_m, None), top_m, FULL
    elif floor and z1[2] < 0:
        s, limit, after = first_crossing_ns(exact, z0, d_ns, 2, None, 0.0), 0.0, EMPTY
    else:
        return LimitedHold(z1, d_ns, FREE, FREE)
    z = exact(s) @ z0
    z[2] = limit
    return LimitedHold(z, s, FREE, after)


def _full_hold(
    model: PumpTankModel, z0: NDArray[np.float64], z1: NDArray[np.float64], d_ns: int, top_m: float
) -> LimitedHold:
    """``hold_with_limits`` of a full tank, ``z1`` the state after the whole hold."""
    exact = model.hold_matrix_uncached_ns
    keep = full_tank_speed(model.params, top_m)
    s = d_ns if z1[1] >= keep else first_crossing_ns(exact, z0, d_ns, 1, None, keep)
    whole = s == d_ns
    z = z1 if whole else exact(s) @ z0
    z[2] = top_m  # (z is a new array: probe rows stay true)
    integral = model.omega_integral_ns(s) if whole else model._omega_integral_ns(s)
    spill = spilled_m3(model.params, float(integral @ z0), top_m, s)
    return LimitedHold(z, s, FULL, FULL if whole else FREE, spill)
