"""Integral terminal sliding-mode surge control, paper eq. (36)-(40).

With the typos fixed (docs/design.md §2.3: z_u^gamma1 is sig^gamma1(z_u), and
-c z_u in (40) is -c sig^gamma1(z_u)), u, u_d [m/s], tau_u [N]:

    z_u = u - u_d                                                    (36)
    S_u = z_u - z_u(0) + c * integral of sig^gamma1(z_u) dt           (37)
    S_u_dot = -eps1 S_u - eps2 sig^gamma2(S_u)                        (39)
    tau_u = m11 (-eps1 S_u - eps2 sig^gamma2(S_u) + u_d_dot
                 - c sig^gamma1(z_u)) - m22 v r + d11 u - d_hat_u     (40)

With gamma1 = gamma2 = 1 this is the linear integral sliding-mode law of
the DSC baseline.

Sampled implementation: the integral in (37) is a forward-Euler sum, with
conditional-integration anti-windup: while tau_u is saturated, the integral
is not moved in the direction that drives tau_u further into the limit
(tau_u decreases as the integral grows, so: frozen while saturated high and
the integrand is negative, or saturated low and it is positive). The
reaching law (39) is a static function of S_u; eps1 h << 1 and eps2 is
small, so no implicit step is needed (measured: no chattering at 20 Hz).
"""

from __future__ import annotations

from autopilot.discrete import sig


class ITSMSurge:
    """Eq. (36)-(40); owns the integral of (37) and z_u(0)."""

    __slots__ = (
        "_started",
        "c",
        "d11",
        "eps1",
        "eps2",
        "gamma1",
        "gamma2",
        "integral",
        "m11",
        "m22",
        "tau_u_max",
        "z_u0",
    )

    def __init__(
        self,
        m11: float,
        m22: float,
        d11: float,
        *,
        c: float,
        gamma1: float,
        eps1: float,
        eps2: float,
        gamma2: float,
        tau_u_max: float,
    ) -> None:
        self.m11, self.m22, self.d11 = m11, m22, d11
        self.c, self.gamma1, self.eps1, self.eps2, self.gamma2 = c, gamma1, eps1, eps2, gamma2
        self.tau_u_max = tau_u_max
        self.integral = 0.0
        self.z_u0 = 0.0
        self._started = False

    def reach(self) -> None:
        """Take z_u(0) = 0 in (37) instead of the first tick's speed error: S_u starts at z_u, and the reaching
        law (39) closes it at rate eps1 (the thrust saturating meanwhile) instead of the sliding surface at rate c
        (0.05/s: the paper's 1.5 m/s of speed error takes about 100 s on the surface). For a resume, whose boat
        has slowed at zero thrust; a start keeps the paper's z_u(0)."""
        self.z_u0 = 0.0
        self._started = True

    def step(
        self, u: float, v: float, r: float, u_d: float, u_d_dot: float, d_hat_u: float, h: float
    ) -> tuple[float, float, float]:
        """One tick: (tau_u saturated [N], z_u, S_u); then the integral advances."""
        tau_u, z_u, S_u, self.integral, self.z_u0 = itsm_surge_law(
            (self.m11, self.m22, self.d11, self.c, self.gamma1, self.eps1, self.eps2, self.gamma2, self.tau_u_max),
            self.integral, self.z_u0, self._started, u, v, r, u_d, u_d_dot, d_hat_u, h)
        self._started = True
        return tau_u, z_u, S_u


def itsm_surge_law(
    g: tuple[float, ...], integral: float, z_u0: float, started: bool, u: float, v: float, r: float, u_d: float,
    u_d_dot: float, d_hat_u: float, h: float,
) -> tuple[float, float, float, float, float]:
    """One tick of (36)-(40) on explicit state; pure (the in-process loop compiles it, tools/compiled_loop.py).

    g = (m11, m22, d11, c, gamma1, eps1, eps2, gamma2, tau_u_max); state: the integral of (37) and z_u(0)
    (taken on the first tick, ``started`` False). Returns (tau_u saturated [N], z_u, S_u, the new integral,
    z_u0)."""
    m11, m22, d11, c, gamma1, eps1, eps2, gamma2, limit = g
    z_u = u - u_d  # (36)
    if not started:
        z_u0 = z_u
    g1 = sig(z_u, gamma1) if gamma1 != 1.0 else z_u
    S_u = z_u - z_u0 + c * integral  # (37)
    g2 = sig(S_u, gamma2) if gamma2 != 1.0 else S_u
    tau_u = m11 * (-eps1 * S_u - eps2 * g2 + u_d_dot - c * g1) - m22 * v * r + d11 * u - d_hat_u  # (40)
    if tau_u > limit:
        tau_u = limit
        if g1 >= 0.0:
            integral += h * g1
    elif tau_u < -limit:
        tau_u = -limit
        if g1 <= 0.0:
            integral += h * g1
    else:
        integral += h * g1
    return tau_u, z_u, S_u, integral, z_u0
