"""The vessel's RK4, compiled: eq. (1)-(2) over one controller period with the command held.

One function, :func:`rk4_held`, integrates the hull of :mod:`sitl.vessel` (the paper's linear
damping, plus Fossen's quadratic terms and first-order thruster lags where a ``[plant]`` has them)
in ``n`` classical Runge-Kutta steps of ``h`` seconds. It is compiled by Numba (``cache=True``:
the machine code is stored beside this file, or in the user's cache where that is read-only, so
only the first run on a machine pays the compilation, 1.6 s measured). Its Python source stays
the reference: ``rk4_held.py_func`` runs the same code interpreted, and the tests compare the two.

The disturbance comes in two parts, as :class:`sitl.environment.Environment` splits it:

- ``samples[row, j]``: the part that depends on time alone (the mission's formulas and the gusts),
  at t0 + j h / 2, j = 0 .. 2n, evaluated beforehand for many periods at once;
- the constant current, which depends on the heading of each RK4 stage:
  d_current = [c11 (cos psi V_n + sin psi V_e), c22 (-sin psi V_n + cos psi V_e), 0].

State array ``st`` (updated in place): x, y [m], psi [rad], u, v [m/s], r [rad/s], and the
thrusters' actual force a_u [N], a_r [N m] (their lag states; unused where a lag is 0).
``hull``: m11, m22, m33, d11, d22, d33, d11_q, d22_q, d33_q, T_u, T_r [s], c11, c22, V_n, V_e [m/s].
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numba.extending import register_jitable

HULL_FIELDS = ("m11", "m22", "m33", "d11", "d22", "d33", "d11_q", "d22_q", "d33_q", "tau_u_lag_s", "tau_r_lag_s")


@register_jitable
def current_force(c11: float, c22: float, v_n: float, v_e: float, cos_psi: float, sin_psi: float) -> tuple:
    """The constant current's part of d [N, N] in surge and sway at a heading psi (given as cos psi, sin psi):
    [c11 (cos psi V_n + sin psi V_e), c22 (-sin psi V_n + cos psi V_e)], the yaw part 0
    (:mod:`sitl.environment` says why). The one source of this formula: the RK4 stages here, the environment's
    evaluation, the vessel's record of the disturbance and the compiled loop all call it."""
    return c11 * (cos_psi * v_n + sin_psi * v_e), c22 * (-sin_psi * v_n + cos_psi * v_e)


@numba.njit(cache=True)
def _rhs(psi: float, u: float, v: float, r: float, a_u: float, a_r: float, tau_u: float, tau_r: float,
         e0: float, e1: float, e2: float, hull: np.ndarray) -> tuple:
    """The right-hand side of (1)-(2) (with the quadratic and lag terms) at one RK4 stage; e: the time part of
    the disturbance, the current added here at this stage's heading."""
    m11, m22, m33, d11, d22, d33 = hull[0], hull[1], hull[2], hull[3], hull[4], hull[5]
    lag_u, lag_r = hull[9], hull[10]
    c, s = math.cos(psi), math.sin(psi)
    if hull[13] != 0.0 or hull[14] != 0.0:
        c_u, c_v = current_force(hull[11], hull[12], hull[13], hull[14], c, s)
        e0 = e0 + c_u
        e1 = e1 + c_v
    force_u = a_u if lag_u > 0.0 else tau_u
    force_r = a_r if lag_r > 0.0 else tau_r
    return (u * c - v * s, u * s + v * c, r,
            (m22 * v * r - d11 * u - hull[6] * abs(u) * u + force_u + e0) / m11,
            (-m11 * u * r - d22 * v - hull[7] * abs(v) * v + e1) / m22,
            ((m11 - m22) * u * v - d33 * r - hull[8] * abs(r) * r + force_r + e2) / m33,
            (tau_u - a_u) / lag_u if lag_u > 0.0 else 0.0,
            (tau_r - a_r) / lag_r if lag_r > 0.0 else 0.0)


@numba.njit(cache=True)
def rk4_held(st: np.ndarray, hull: np.ndarray, tau_u: float, tau_r: float, samples: np.ndarray, row: int,
             n: int, h: float) -> None:
    """n RK4 steps of h [s] of (1)-(2) with (tau_u, tau_r) held; st updated in place."""
    x, y, psi, u, v, r, a_u, a_r = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7]
    hh = 0.5 * h
    h6 = h / 6.0
    d = samples[row]
    for k in range(n):
        j = 2 * k
        k1 = _rhs(psi, u, v, r, a_u, a_r, tau_u, tau_r, d[j, 0], d[j, 1], d[j, 2], hull)
        k2 = _rhs(psi + hh * k1[2], u + hh * k1[3], v + hh * k1[4], r + hh * k1[5], a_u + hh * k1[6],
                  a_r + hh * k1[7], tau_u, tau_r, d[j + 1, 0], d[j + 1, 1], d[j + 1, 2], hull)
        k3 = _rhs(psi + hh * k2[2], u + hh * k2[3], v + hh * k2[4], r + hh * k2[5], a_u + hh * k2[6],
                  a_r + hh * k2[7], tau_u, tau_r, d[j + 1, 0], d[j + 1, 1], d[j + 1, 2], hull)
        k4 = _rhs(psi + h * k3[2], u + h * k3[3], v + h * k3[4], r + h * k3[5], a_u + h * k3[6],
                  a_r + h * k3[7], tau_u, tau_r, d[j + 2, 0], d[j + 2, 1], d[j + 2, 2], hull)
        x += h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0])
        y += h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1])
        psi += h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2])
        u += h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3])
        v += h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4])
        r += h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
        a_u += h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6])
        a_r += h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7])
    st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7] = x, y, psi, u, v, r, a_u, a_r


@register_jitable
def start_disturbance(samples: np.ndarray, row: int, psi: float, hull: np.ndarray) -> tuple:
    """The true disturbance [N, N, N m] at the start of the period ``samples[row]`` integrates: its time part
    there and the current at the heading psi [rad] the period starts on (VesselSim.d_start and the compiled
    loop's rows both take it from here)."""
    d0, d1, d2 = samples[row, 0, 0], samples[row, 0, 1], samples[row, 0, 2]
    if hull[13] != 0.0 or hull[14] != 0.0:
        c_u, c_v = current_force(hull[11], hull[12], hull[13], hull[14], math.cos(psi), math.sin(psi))
        d0 += c_u
        d1 += c_v
    return d0, d1, d2


@register_jitable
def advance_held(st: np.ndarray, hull: np.ndarray, tau_u: float, tau_r: float, u_max: float, r_max: float,
                 samples: np.ndarray, row: int, n: int, h: float) -> tuple:
    """One period: the command clamped to the thrusters' physical limits |tau| <= tau_max, then n RK4 steps of
    h [s] with it held (rk4_held). Returns the force applied (tau_u, tau_r). VesselSim.advance and the compiled
    loop both step the vessel through it."""
    tau_u = min(max(tau_u, -u_max), u_max)
    tau_r = min(max(tau_r, -r_max), r_max)
    rk4_held(st, hull, tau_u, tau_r, samples, row, n, h)
    return tau_u, tau_r
