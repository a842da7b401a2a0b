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
        z1 = wrap(psi - psi_d)
        alpha = -self.k1 * z1 + psi_d_dot - self.s1 * z1  # (22), exponent 1, no compensation
        if not self._started:
            self.beta1 = alpha
            self._started = True
        # first-order filter, exact under a held input
        self.beta1 = alpha + (self.beta1 - alpha) * self._a
        beta1_dot = (alpha - self.beta1) / self.T_f
        z2 = r - self.beta1
        m33 = self.m33
        tau_r = (
            model_terms_28(self.m11, self.m22, m33, self.d33, u, v, r, d_hat_r, beta1_dot, z1)
            - m33 * self._kin * z2
        )  # (28), exponents 1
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
        e = wrap(psi_d - psi)
        tau_r = self.Kp * e + self.Ki * self.integral - self.Kd * r
        limit = self.tau_r_max
        # conditional integration: do not integrate further into a limit
        if not ((tau_r >= limit and e > 0.0) or (tau_r <= -limit and e < 0.0)):
            self.integral += h * e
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
        e = u_d - u
        tau_u = self.Kp * e + self.Ki * self.integral
        limit = self.tau_u_max
        if tau_u > limit:
            tau_u = limit
            if e < 0.0:
                self.integral += h * e
        elif tau_u < -limit:
            tau_u = -limit
            if e > 0.0:
                self.integral += h * e
        else:
            self.integral += h * e
        return tau_u, -e, self.integral
