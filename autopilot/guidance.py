"""LOS guidance for a curve-parametrized path, paper eq. (3)-(5), (12)-(13).

Frames: position (x, y) [m] in local NED; body velocities u, v [m/s]. The
virtual target sits at p(theta) on the path; theta is this law's state.

    psi_F = atan2(y_d'(theta), x_d'(theta))                           (3)
    [x_e, y_e] = R(-psi_F) [x - x_d, y - y_d]                          (4)
    psi_d = psi_F - atan(tan(beta) + y_e / Delta),  tan(beta) = v / u   (12)
    u_tar = k0 x_e + U_r cos(psi - psi_F + beta)                        (13)
    theta_dot = u_tar / |p'(theta)|     (docs/design.md §2.4: u_tar is a speed)

Deviations and choices:

- U_r cos(psi - psi_F + beta) is computed as u cos(psi - psi_F) - v sin(psi -
  psi_F), which is the same for u > 0 and needs no atan.
- (12) needs u > 0 (docs/design.md §2.7): tan(beta) uses max(u, u_min).
- theta is integrated by forward Euler at the controller step; k0 h << 1
  at 20-200 Hz, so this is accurate and stable.
- psi_d_dot, needed by (22), is the exact time derivative of (12) along the
  model (docs/design.md §2.5): with q = v/u + y_e/Delta,
  psi_d_dot = psi_F_dot - q_dot / (1 + q^2),
  psi_F_dot = kappa_theta theta_dot, kappa_theta = (x'y'' - y'x'')/|p'|^2,
  q_dot = (v_dot u - v u_dot)/u^2 + y_e_dot/Delta,
  y_e_dot = u sin(psi - psi_F) + v cos(psi - psi_F) - psi_F_dot x_e  (5),
  with u_dot, v_dot from (2) using the current tau_u and the observer's
  estimates (passed in by the controller). tests/test_guidance.py checks it
  against a numerical derivative.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from mission.paths import PathError

PathEval = Callable[[float], tuple[float, float, float, float, float, float]]


def path_errors(path: PathEval, x: float, y: float, theta: float) -> tuple[float, float, float]:
    """(x_e, y_e, psi_F) of the position (x, y) against the path point at theta, eq. (3)-(4)."""
    xd, yd, dx, dy, _, _ = path(theta)
    return errors_at(xd, yd, dx, dy, x, y)


def errors_at(xd: float, yd: float, dx: float, dy: float, x: float, y: float) -> tuple[float, float, float]:
    """(x_e, y_e, psi_F) of (x, y) against the path point (xd, yd) with tangent (dx, dy), eq. (3)-(4). Pure."""
    psi_F = math.atan2(dy, dx)
    c, s = math.cos(psi_F), math.sin(psi_F)
    ex, ey = x - xd, y - yd
    return c * ex + s * ey, -s * ex + c * ey, psi_F


class LOSGuidance:
    """Eq. (4), (12), (13) and the theta update; owns theta.

    Delta [m] look-ahead distance, k0 [1/s] target-speed gain, u_min [m/s]
    the surge floor used in tan(beta).
    """

    __slots__ = ("Delta", "k0", "path", "theta", "u_min")

    def __init__(self, path: PathEval, Delta: float, k0: float, theta0: float, u_min: float = 0.1) -> None:
        self.path = path
        self.Delta = Delta
        self.k0 = k0
        self.u_min = u_min
        self.theta = theta0

    def errors(self, x: float, y: float, theta: float) -> tuple[float, float, float]:
        """(x_e, y_e, psi_F) at theta, eq. (3)-(4)."""
        return path_errors(self.path, x, y, theta)

    def step(
        self, x: float, y: float, psi: float, u: float, v: float, u_dot: float, v_dot: float, h: float
    ) -> tuple[float, float, float, float, float, float, float]:
        """One tick: (psi_d, psi_d_dot, x_e, y_e, psi_F, theta, u_tar), then theta += h theta_dot.

        The returned theta is the one the errors refer to (before the update).
        """
        theta = self.theta
        xd, yd, dx, dy, ddx, ddy = self.path(theta)
        if dx * dx + dy * dy == 0.0:
            raise PathError(f"path is degenerate (|p'(theta)| = 0) at theta={theta:g}")
        psi_d, psi_d_dot, x_e, y_e, psi_F, theta_dot, u_tar = los_law(
            xd, yd, dx, dy, ddx, ddy, x, y, psi, u, v, u_dot, v_dot, self.Delta, self.k0, self.u_min)
        self.theta = theta + h * theta_dot
        return psi_d, psi_d_dot, x_e, y_e, psi_F, theta, u_tar


def los_law(
    xd: float, yd: float, dx: float, dy: float, ddx: float, ddy: float, x: float, y: float, psi: float, u: float,
    v: float, u_dot: float, v_dot: float, Delta: float, k0: float, u_min: float,
) -> tuple[float, float, float, float, float, float, float]:
    """(4), (12), (13) and (5) at the path point p = (xd, yd), p' = (dx, dy) (not zero), p'' = (ddx, ddy): returns
    (psi_d, psi_d_dot, x_e, y_e, psi_F, theta_dot, u_tar). Pure (the in-process loop compiles it,
    tools/compiled_loop.py)."""
    speed2 = dx * dx + dy * dy
    speed = math.sqrt(speed2)
    c, s = dx / speed, dy / speed  # cos(psi_F), sin(psi_F)
    psi_F = math.atan2(dy, dx)
    ex, ey = x - xd, y - yd
    x_e = c * ex + s * ey
    y_e = -s * ex + c * ey
    # psi - psi_F without computing it twice
    cp, sp = math.cos(psi), math.sin(psi)
    cd = cp * c + sp * s  # cos(psi - psi_F)
    sd = sp * c - cp * s  # sin(psi - psi_F)
    u_tar = k0 * x_e + u * cd - v * sd  # (13)
    theta_dot = u_tar / speed
    uu = u if u > u_min else u_min
    q = v / uu + y_e / Delta
    psi_d = psi_F - math.atan(q)  # (12)
    psi_F_dot = (dx * ddy - dy * ddx) / speed2 * theta_dot
    y_e_dot = u * sd + v * cd - psi_F_dot * x_e  # (5)
    # d/dt (v / max(u, u_min)): u is frozen at u_min below the floor
    dq_beta = (v_dot * u - v * u_dot) / (u * u) if u > u_min else v_dot / uu
    q_dot = dq_beta + y_e_dot / Delta
    psi_d_dot = psi_F_dot - q_dot / (1.0 + q * q)
    return psi_d, psi_d_dot, x_e, y_e, psi_F, theta_dot, u_tar
