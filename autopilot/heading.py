"""Finite-time backstepping heading control, paper eq. (20)-(28).

Errors (20)-(21), psi [rad], r [rad/s]:

    z1 = wrap(psi - psi_d),   z2 = r - beta1
    varpi1 = z1 - zeta1,      varpi2 = z2 - zeta2

Virtual yaw-rate law (22) [rad/s], filtered by the Levant differentiator
(16) into beta1 ~ alpha and beta1_dot ~ alpha_dot:

    alpha = -k1 z1 + psi_d_dot - s1 sig^gamma(varpi1)                  (22)

Filter-error compensators (23)-(24):

    zeta1_dot = -k1 zeta1 + (beta1 - alpha) + zeta2 - rho1 sign(zeta1)  (23)
    zeta2_dot = -k2 zeta2 - zeta1 - rho2 sign(zeta2)                    (24)

Yaw moment (28) [N m], with the estimate d_hat_r in place of the printed
d_r (docs/design.md §2.2):

    tau_r = -(m11 - m22) u v + d33 r - d_hat_r + m33 beta1_dot
            - m33 z1 - m33 k2 z2 - m33 s2 sig^gamma(varpi2)             (28)

Sampled-data deviations (docs/paper.md, "Sampled-data implementation"):

- The inner loop gain k2 in (28) is replaced by its pole-matched value
  (1 - exp(-k2 h)) / h: with the command held, z2 then decays by exp(-k2 h)
  per step as in continuous time. The printed gain gives 1 - k2 h = -1.4 at
  50 Hz, an unstable loop (docs/design.md §3). Same limit as h -> 0.
- The compensators are stepped by backward Euler, the coupling taken
  Gauss-Seidel (zeta2_k in (23), zeta1_{k+1} in (24)), each sign() solved
  exactly by soft thresholding. In explicit mode: forward Euler.
- The order in one tick: alpha from zeta_k; the filter; tau_r; then the
  compensators advance with this tick's filter error beta1 - alpha.
"""

from __future__ import annotations

from autopilot.angles import wrap
from autopilot.differentiator import LevantDifferentiator, levant_step
from autopilot.discrete import pole_matched_gain, sig, sign, soft_threshold


def model_terms_28(
    m11: float, m22: float, m33: float, d33: float, u: float, v: float, r: float, d_hat_r: float,
    beta1_dot: float, z1: float,
) -> float:
    """The model-cancelling part of (28) [N m], shared by the FT and DSC laws:

    -(m11 - m22) u v + d33 r - d_hat_r + m33 beta1_dot - m33 z1.
    The feedback on z2 (and varpi2) is added by each law.
    """
    return -(m11 - m22) * u * v + d33 * r - d_hat_r + m33 * (beta1_dot - z1)


class FiniteTimeHeading:
    """Eq. (20)-(28); owns the differentiator (16) and the compensators zeta1, zeta2."""

    __slots__ = (
        "_h",
        "_k2h",
        "d33",
        "filter",
        "gamma",
        "implicit",
        "k1",
        "k2",
        "m11",
        "m22",
        "m33",
        "rho1",
        "rho2",
        "s1",
        "s2",
        "zeta1",
        "zeta2",
    )

    def __init__(
        self,
        m: tuple[float, float, float],
        d33: float,
        *,
        k1: float,
        k2: float,
        s1: float,
        s2: float,
        gamma: float,
        rho1: float,
        rho2: float,
        l1: float,
        l2: float,
        implicit: bool = True,
        phi: float = 0.0,
    ) -> None:
        self.m11, self.m22, self.m33 = m
        self.d33 = d33
        self.k1, self.k2, self.s1, self.s2, self.gamma = k1, k2, s1, s2, gamma
        self.rho1, self.rho2 = rho1, rho2
        self.implicit = implicit
        self.filter = LevantDifferentiator(l1, l2, implicit, phi)
        self.zeta1 = 0.0
        self.zeta2 = 0.0
        self._h = -1.0
        self._k2h = k2

    def k2_effective(self, h: float) -> float:
        """k2 in (28) at step h: pole-matched in implicit mode, as printed in explicit."""
        if h != self._h:
            self._h = h
            self._k2h = pole_matched_gain(self.k2, h) if self.implicit else self.k2
        return self._k2h

    def step(
        self, psi: float, r: float, psi_d: float, psi_d_dot: float, u: float, v: float, d_hat_r: float, h: float
    ) -> tuple[float, float, float, float, float, float]:
        """One tick: returns (tau_r [N m], z1, z2, alpha, beta1, beta1_dot)."""
        f = self.filter
        tau_r, z1, z2, alpha, beta1_dot, self.zeta1, self.zeta2, f.beta1, f.beta2 = ft_heading_law(
            (self.m11, self.m22, self.m33, self.d33, self.k1, self.k2, self.s1, self.s2, self.gamma, self.rho1,
             self.rho2, f.l1, f.l2, f.phi), self.implicit, self.k2_effective(h),
            self.zeta1, self.zeta2, f.beta1, f.beta2, f._started, psi, r, psi_d, psi_d_dot, u, v, d_hat_r, h)
        f._started = True
        return tau_r, z1, z2, alpha, f.beta1, beta1_dot


def ft_heading_law(
    g: tuple[float, ...], implicit: bool, k2h: float, zeta1: float, zeta2: float, beta1: float, beta2: float,
    started: bool, psi: float, r: float, psi_d: float, psi_d_dot: float, u: float, v: float, d_hat_r: float,
    h: float,
) -> tuple[float, float, float, float, float, float, float, float, float]:
    """One tick of (20)-(28) on explicit state; pure (the in-process loop compiles it, tools/compiled_loop.py).

    g = (m11, m22, m33, d33, k1, k2, s1, s2, gamma, rho1, rho2, l1, l2, phi); k2h the gain k2 of (28) at this
    step (:meth:`FiniteTimeHeading.k2_effective`); state: the compensators zeta1, zeta2 and the filter (16)'s
    beta1, beta2, started. Returns (tau_r [N m], z1, z2, alpha, beta1_dot, and the new zeta1, zeta2, beta1,
    beta2)."""
    m11, m22, m33, d33, k1, k2, s1, s2, gamma, rho1, rho2, l1, l2, phi = g
    z1 = wrap(psi - psi_d)  # (20)
    varpi1 = z1 - zeta1  # (21)
    alpha = -k1 * z1 + psi_d_dot - s1 * sig(varpi1, gamma)  # (22)
    beta1, beta2, beta1_dot = levant_step(beta1, beta2, started, alpha, h, l1, l2, implicit, phi)  # (16)
    z2 = r - beta1  # (20)
    varpi2 = z2 - zeta2  # (21)
    tau_r = (
        model_terms_28(m11, m22, m33, d33, u, v, r, d_hat_r, beta1_dot, z1)
        - m33 * k2h * z2
        - m33 * s2 * sig(varpi2, gamma)
    )  # (28)
    filt_err = beta1 - alpha
    if implicit:  # (23)-(24), backward Euler, sign() exact
        z1n, _ = soft_threshold(zeta1 + h * (filt_err + zeta2), h * rho1)
        zeta1 = z1n / (1.0 + h * k1)
        z2n, _ = soft_threshold(zeta2 - h * zeta1, h * rho2)
        zeta2 = z2n / (1.0 + h * k2)
    else:  # forward Euler
        zeta1, zeta2 = (zeta1 + h * (-k1 * zeta1 + filt_err + zeta2 - rho1 * sign(zeta1)),
                        zeta2 + h * (-k2 * zeta2 - zeta1 - rho2 * sign(zeta2)))
    return tau_r, z1, z2, alpha, beta1_dot, zeta1, zeta2, beta1, beta2


def hold_heading(psi: float, r: float, u: float, v: float, psi_hold: float, m11: float, m22: float, m33: float,
                 d33: float, d_hat_r: float, tau_r_max: float, omega: float = 2.0) -> float:
    """Not the paper's: a yaw moment [N m] that holds the heading psi_hold [rad] while the boat coasts (the
    autopilot paused on a SITL boat). The model part of (28), -(m11 - m22) u v + d33 r - d_hat_r, cancels the
    Munk moment, the damping and the estimated disturbance (on the paper's hull the Munk moment alone turned a
    coasting boat 1.3 rad in 2.4 s: 12 N m against the 6 N m of a plain PD), and the rest places the yaw error as
    a critically damped second-order loop of omega [rad/s]; saturated. Holding the heading keeps an unstable
    hull from turning its surge into sway while it coasts, so that it can get going on the path again."""
    e = wrap(psi - psi_hold)
    tau_r = model_terms_28(m11, m22, m33, d33, u, v, r, d_hat_r, 0.0, 0.0) - m33 * (omega * omega * e + 2.0 * omega * r)
    return max(-tau_r_max, min(tau_r_max, tau_r))
