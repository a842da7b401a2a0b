"""Comparison heading laws on the same LOS guidance and observer.

- :class:`DSCHeading`: the paper's comparison, dynamic-surface backstepping:
  (22) and (28) with exponents 1 (sig^gamma(x) -> x), no filter-error
  compensation (zeta = 0, so varpi = z), and a first-order filter
  T_f beta1_dot + beta1 = alpha instead of the Levant differentiator (16).
  Its surge law is :class:`autopilot.surge.ITSMSurge` with gamma1 = gamma2 = 1.
- :class:`PIDHeading` (+ :class:`PISurge`): a classic PID on the heading
  error with the derivative on the measured yaw rate (-Kd r), and a PI on
  surge; the observer still runs (for its estimates) but the laws do not
  use it. The paper's vessel is directionally unstable (the Munk moment
  (m11 - m22) u v with m22 > m11), so Kp must be large. The derivative is
  on -r, not on psi_d_dot - r: (12) compensates sideslip, so psi_d moves
  with psi through v (d psi_d / d psi ~ 0.76 in the first turn) and the
  psi_d_dot term made the loop unstable there (measured: divergence at
  t ~ 10 s for every gain set tried, 50 and 100 Hz).

Units: psi [rad], r [rad/s], tau_r [N m], u [m/s], tau_u [N].
"""

from __future__ import annotations

import math

from autopilot.angles import wrap
from autopilot.discrete import pole_matched_gain
from autopilot.heading import model_terms_28


class DSCHeading:
    """Dynamic-surface heading law; owns the first-order filter state beta1."""

    __slots__ = ("T_f", "_a", "_h", "_kin", "_started", "beta1", "d33", "k1", "k2", "m11", "m22", "m33", "s1", "s2")

    def __init__(
        self, m: tuple[float, float, float], d33: float, *, k1: float, k2: float, s1: float, s2: float, T_f: float
    ) -> None:
        self.m11, self.m22, self.m33 = m
        self.d33 = d33
        self.k1, self.k2, self.s1, self.s2, self.T_f = k1, k2, s1, s2, T_f
        self.beta1 = 0.0
        self._started = False
        self._h = -1.0
        self._kin = 0.0
        self._a = 0.0

    def step(
        self, psi: float, r: float, psi_d: float, psi_d_dot: float, u: float, v: float, d_hat_r: float, h: float
    ) -> tuple[float, float, float, float, float, float]:
        """One tick: (tau_r, z1, z2, alpha, beta1, beta1_dot)."""
        if h != self._h:
            self._h = h
            # (28)'s linear inner gain k2 + s2 (exponent 1), pole-matched like the FT law
            self._kin = pole_matched_gain(self.k2 + self.s2, h)
            self._a = math.exp(-h / self.T_f)
        tau_r, z1, z2, alpha, self.beta1, beta1_dot = dsc_heading_law(
            (self.m11, self.m22, self.m33, self.d33, self.k1, self.s1, self.T_f), self._kin, self._a, self.beta1,
            self._started, psi, r, psi_d, psi_d_dot, u, v, d_hat_r)
        self._started = True
        return tau_r, z1, z2, alpha, self.beta1, beta1_dot


class PIDHeading:
    """PID on e = wrap(psi_d - psi); owns the integral, with anti-windup."""

    __slots__ = ("Kd", "Ki", "Kp", "integral", "tau_r_max")

    def __init__(self, *, Kp: float, Ki: float, Kd: float, tau_r_max: float) -> None:
        self.Kp, self.Ki, self.Kd = Kp, Ki, Kd
        self.tau_r_max = tau_r_max
        self.integral = 0.0

    def step(
        self, psi: float, r: float, psi_d: float, psi_d_dot: float, u: float, v: float, d_hat_r: float, h: float
    ) -> tuple[float, float, float, float, float, float]:
        """One tick: (tau_r, z1, z2, r_cmd, r_cmd, 0) with r_cmd = psi_d_dot."""
        tau_r, e, self.integral = pid_heading_law(self.Kp, self.Ki, self.Kd, self.tau_r_max, self.integral, psi, r,
                                                  psi_d, h)
        return tau_r, -e, r - psi_d_dot, psi_d_dot, psi_d_dot, 0.0


class PISurge:
    """PI on u_d - u [m/s] -> tau_u [N]; owns the integral, with anti-windup."""

    __slots__ = ("Ki", "Kp", "integral", "tau_u_max")

    def __init__(self, *, Kp: float, Ki: float, tau_u_max: float) -> None:
        self.Kp, self.Ki = Kp, Ki
        self.tau_u_max = tau_u_max
        self.integral = 0.0

    def step(
        self, u: float, v: float, r: float, u_d: float, u_d_dot: float, d_hat_u: float, h: float
    ) -> tuple[float, float, float]:
        """One tick: (tau_u saturated, z_u, integral)."""
        tau_u, e, self.integral = pi_surge_law(self.Kp, self.Ki, self.tau_u_max, self.integral, u, u_d, h)
        return tau_u, -e, self.integral


# The laws on explicit state: pure (the in-process loop compiles them, tools/compiled_loop.py).


def dsc_heading_law(
    g: tuple[float, ...], kin: float, a: float, beta1: float, started: bool, psi: float, r: float, psi_d: float,
    psi_d_dot: float, u: float, v: float, d_hat_r: float,
) -> tuple[float, float, float, float, float, float]:
    """One tick of the DSC law: g = (m11, m22, m33, d33, k1, s1, T_f), kin the pole-matched inner gain, a =
    exp(-h / T_f); returns (tau_r, z1, z2, alpha, the new beta1, beta1_dot)."""
    m11, m22, m33, d33, k1, s1, T_f = g
    z1 = wrap(psi - psi_d)
    alpha = -k1 * z1 + psi_d_dot - s1 * z1  # (22), exponent 1, no compensation
    if not started:
        beta1 = alpha
    beta1 = alpha + (beta1 - alpha) * a  # first-order filter, exact under a held input
    beta1_dot = (alpha - beta1) / T_f
    z2 = r - beta1
    tau_r = model_terms_28(m11, m22, m33, d33, u, v, r, d_hat_r, beta1_dot, z1) - m33 * kin * z2  # (28), exponents 1
    return tau_r, z1, z2, alpha, beta1, beta1_dot


def pid_heading_law(Kp: float, Ki: float, Kd: float, limit: float, integral: float, psi: float, r: float,
                    psi_d: float, h: float) -> tuple[float, float, float]:
    """One tick of the PID: returns (tau_r unsaturated, e = wrap(psi_d - psi), the new integral)."""
    e = wrap(psi_d - psi)
    tau_r = Kp * e + Ki * integral - Kd * r
    # conditional integration: do not integrate further into a limit
    if not ((tau_r >= limit and e > 0.0) or (tau_r <= -limit and e < 0.0)):
        integral += h * e
    return tau_r, e, integral


def pi_surge_law(Kp: float, Ki: float, limit: float, integral: float, u: float, u_d: float,
                 h: float) -> tuple[float, float, float]:
    """One tick of the PI: returns (tau_u saturated, e = u_d - u, the new integral)."""
    e = u_d - u
    tau_u = Kp * e + Ki * integral
    if tau_u > limit:
        tau_u = limit
        if e < 0.0:
            integral += h * e
    elif tau_u < -limit:
        tau_u = -limit
        if e > 0.0:
            integral += h * e
    else:
        integral += h * e
    return tau_u, e, integral
