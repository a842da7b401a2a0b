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

from collections.abc import Sequence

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
        MX, self._f_prev = observer_start(self.m11, self.m22, self.m33, self.d11, self.d22, self.d33, u, v, r)
        self.MX = list(MX)
        if d_hat is not None:
            self.d_hat = list(d_hat)
        self.Pi = [0.0, 0.0, 0.0]
        self._started = True

    def step(self, u: float, v: float, r: float, tau_u: float, tau_r: float, h: float) -> list[float]:
        """Advance over an interval of h [s] with (tau_u, 0, tau_r) held; returns d_hat.

        (u, v, r) is the velocity measured at the end of the interval.
        """
        if not self._started:
            self.reset(u, v, r)
            return self.d_hat
        MX, d_hat, Pi, self._f_prev = observer_step(
            self.implicit, self.m11, self.m22, self.m33, self.d11, self.d22, self.d33, self.MX, self.d_hat,
            self.Pi, self._f_prev, u, v, r, tau_u, tau_r, h, self.mu1, self.mu2, self.phi)
        self.MX, self.d_hat, self.Pi = list(MX), list(d_hat), list(Pi)
        return self.d_hat


def model_forces(m11: float, m22: float, d11: float, d22: float, d33: float, u: float, v: float,
                 r: float) -> tuple[float, float, float]:
    """f(nu) of (2): the model's Coriolis and damping forces [N, N, N m]. Pure."""
    return (m22 * v * r - d11 * u, -m11 * u * r - d22 * v, (m11 - m22) * u * v - d33 * r)


def surge_sway_accelerations(m11: float, m22: float, d11: float, d22: float, u: float, v: float, r: float,
                             tau_u: float, d_u: float, d_v: float) -> tuple[float, float]:
    """(u_dot, v_dot) [m/s^2] of (2) under the surge force tau_u [N] and the disturbances d_u, d_v [N]. Pure."""
    return (m22 * v * r - d11 * u + tau_u + d_u) / m11, (-m11 * u * r - d22 * v + d_v) / m22


def observer_start(m11: float, m22: float, m33: float, d11: float, d22: float, d33: float, u: float, v: float,
                   r: float) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """The observer's start (or restart after a gap) on the measured velocity: (MX, f(nu)), with Pi = 0 and
    d_hat kept by the caller. Pure: :class:`DisturbanceObserver` and the compiled loop both call it."""
    return (m11 * u, m22 * v, m33 * r), model_forces(m11, m22, d11, d22, d33, u, v, r)


def observer_step(implicit: bool, m11: float, m22: float, m33: float, d11: float, d22: float, d33: float,
                  MX: Sequence[float], d_hat: Sequence[float], Pi: Sequence[float], f_old: Sequence[float],
                  u: float, v: float, r: float, tau_u: float,
                  tau_r: float, h: float, mu1: float, mu2: float, phi: tuple) -> tuple:
    """(8)-(10) on all three axes over an interval of h [s] with (tau_u, 0, tau_r) held, to the velocity (u, v, r)
    measured at its end: returns the new (MX, d_hat, Pi, f(nu)). phi: the boundary layer per axis [N s, N m s].
    Pure: :class:`DisturbanceObserver` and the compiled loop both call it."""
    f_new = model_forces(m11, m22, d11, d22, d33, u, v, r)
    mx0, dh0, pi0 = observer_axis(implicit, m11 * u, MX[0], d_hat[0], Pi[0], f_old[0], f_new[0], tau_u, h, mu1,
                                  mu2, phi[0])
    mx1, dh1, pi1 = observer_axis(implicit, m22 * v, MX[1], d_hat[1], Pi[1], f_old[1], f_new[1], 0.0, h, mu1,
                                  mu2, phi[1])
    mx2, dh2, pi2 = observer_axis(implicit, m33 * r, MX[2], d_hat[2], Pi[2], f_old[2], f_new[2], tau_r, h, mu1,
                                  mu2, phi[2])
    return (mx0, mx1, mx2), (dh0, dh1, dh2), (pi0, pi1, pi2), f_new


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
