"""Finite-time disturbance observer, paper eq. (8)-(11).

Per body axis i in (u, v, r), with mass m_i and velocity nu_i:

    Pi = M nu - M X                                                  (8)
    X_dot = M^-1 [f(nu) + tau + mu1 sig^(1/2)(Pi) + d_hat]            (9)
    d_hat = integral of mu2 sign(Pi) dt                               (10)

so that Pi_dot = -mu1 sig^(1/2)(Pi) + (d - d_hat), a super-twisting pair
(11) that reaches Pi = 0, d_hat = d in finite time when |d_dot| is bounded
(mu1 = 20, mu2 = 6 satisfy the standard conditions for |d_dot| <= 1 N/s,
docs/design.md §2.6). Units: d_hat in N (u, v) and N m (r); mu2 in N/s.

Sampled implementation. The state is the momentum estimate MX and d_hat.
Over one sample interval of length h the applied command tau is held (it
is what the controller sent at the previous tick, after saturation).

- implicit (default): backward Euler with the set-valued sign solved in
  closed form (:func:`autopilot.discrete.super_twisting_implicit`); f(nu)
  integrated by the trapezoid rule between the two measured velocities.
- explicit: forward Euler of (9)-(10) at the left end of the interval,
  kept so the difference can be shown (docs/design.md §3).
- phi > 0 (``[controller.observer] phi`` [m/s, rad/s], a deviation from
  (9)-(10) for noisy states): within |Pi| <= m_i phi the sig^(1/2) and sign terms are
  their secants at phi, so noise that keeps Pi small moves d_hat linearly
  (by h mu2 Pi / phi) instead of by a full h mu2 step of either sign.
"""

from __future__ import annotations

from autopilot.discrete import sig, sign, super_twisting_layered


class DisturbanceObserver:
    """Observer (8)-(10) for the 3-DOF model (2); owns MX and d_hat per axis."""

    __slots__ = (
        "MX",
        "Pi",
        "_f_prev",
        "_started",
        "d11",
        "d22",
        "d33",
        "d_hat",
        "implicit",
        "m11",
        "m22",
        "m33",
        "mu1",
        "mu2",
        "phi",
    )

    def __init__(
        self,
        m: tuple[float, float, float],
        d: tuple[float, float, float],
        mu1: float,
        mu2: float,
        implicit: bool = True,
        phi: float = 0.0,
    ) -> None:
        self.m11, self.m22, self.m33 = m
        self.d11, self.d22, self.d33 = d
        self.mu1 = mu1
        self.mu2 = mu2
        self.implicit = implicit
        # boundary layer per axis [N s, N m s]: phi [m/s, rad/s] as a velocity error, times each axis's mass
        self.phi = (self.m11 * phi, self.m22 * phi, self.m33 * phi)
        self.MX = [0.0, 0.0, 0.0]
        self.d_hat = [0.0, 0.0, 0.0]
        self.Pi = [0.0, 0.0, 0.0]
        self._f_prev = (0.0, 0.0, 0.0)
        self._started = False

    def f(self, u: float, v: float, r: float) -> tuple[float, float, float]:
        """f(nu) of (2): the model's Coriolis and damping forces [N, N, N m]."""
        return model_forces(self.m11, self.m22, self.d11, self.d22, self.d33, u, v, r)

    def reset(self, u: float, v: float, r: float, d_hat: tuple[float, float, float] | None = None) -> None:
        """Start (or restart after a gap) at Pi = 0, keeping d_hat unless given."""
        self.MX = [self.m11 * u, self.m22 * v, self.m33 * r]
        if d_hat is not None:
            self.d_hat = list(d_hat)
        self.Pi = [0.0, 0.0, 0.0]
        self._f_prev = self.f(u, v, r)
        self._started = True

    def step(self, u: float, v: float, r: float, tau_u: float, tau_r: float, h: float) -> list[float]:
        """Advance over an interval of h [s] with (tau_u, 0, tau_r) held; returns d_hat.

        (u, v, r) is the velocity measured at the end of the interval.
        """
        if not self._started:
            self.reset(u, v, r)
            return self.d_hat
        f_new = self.f(u, v, r)
        f_old = self._f_prev
        P = (self.m11 * u, self.m22 * v, self.m33 * r)
        tau = (tau_u, 0.0, tau_r)
        MX, d_hat, Pi = self.MX, self.d_hat, self.Pi
        mu1, mu2 = self.mu1, self.mu2
        implicit, phi = self.implicit, self.phi
        for i in range(3):
            MX[i], d_hat[i], Pi[i] = observer_axis(implicit, P[i], MX[i], d_hat[i], Pi[i], f_old[i], f_new[i],
                                                   tau[i], h, mu1, mu2, phi[i])
        self._f_prev = f_new
        return d_hat


def model_forces(m11: float, m22: float, d11: float, d22: float, d33: float, u: float, v: float,
                 r: float) -> tuple[float, float, float]:
    """f(nu) of (2): the model's Coriolis and damping forces [N, N, N m]. Pure."""
    return (m22 * v * r - d11 * u, -m11 * u * r - d22 * v, (m11 - m22) * u * v - d33 * r)


def surge_sway_accelerations(m11: float, m22: float, d11: float, d22: float, u: float, v: float, r: float,
                             tau_u: float, d_u: float, d_v: float) -> tuple[float, float]:
    """(u_dot, v_dot) [m/s^2] of (2) under the surge force tau_u [N] and the disturbances d_u, d_v [N]. Pure."""
    return (m22 * v * r - d11 * u + tau_u + d_u) / m11, (-m11 * u * r - d22 * v + d_v) / m22


def observer_axis(implicit: bool, P: float, MX: float, d_hat: float, Pi: float, f_old: float, f_new: float,
                  tau: float, h: float, mu1: float, mu2: float, phi: float) -> tuple[float, float, float]:
    """One axis of (8)-(10) over an interval of h [s] with tau held: the measured momentum P at its end, the
    estimate MX, d_hat and Pi at its start, f(nu) at both ends; returns the new (MX, d_hat, Pi). Pure (the
    in-process loop compiles it, tools/compiled_loop.py)."""
    if implicit:
        w = P - MX - h * (0.5 * (f_old + f_new) + tau + d_hat)
        e, s = super_twisting_layered(w, h, mu1, mu2, phi)
        return P - e, d_hat + h * mu2 * s, e
    MX = MX + h * (f_old + tau + mu1 * sig(Pi, 0.5) + d_hat)
    return MX, d_hat + h * mu2 * sign(Pi), P - MX
