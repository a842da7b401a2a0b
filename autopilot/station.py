"""Station keeping for the underactuated boat: hold a point against current, wind and gusts (the "holding" mode).

Not the paper's: Jin et al. follow paths only. The law is weathervaning station keeping (Fossen & Strand,
"Nonlinear passive weather optimal positioning control (WOPC) system for ships and rigs", IEEE TCST 9(1), 2001;
Fossen, Handbook of Marine Craft Hydrodynamics and Motion Control, 2011, ch. 13): a boat that cannot push
sideways points its bow along the force it needs, so that the water's steady push comes on its stern and never
across it; surge thrust then cancels the drift and the heading carries the correction across. It is built of
what the autopilot already has: the finite-time observer's d_hat (paper eq. (8)-(10), stepped here as when
following) and the model part of the yaw law (28) (autopilot.heading.hold_heading).

With p = (x, y) north, east [m], psi [rad], (u, v, r) the body velocities, the point p_t and the observer's
(d_hat_u, d_hat_v) [N]:

    D = R(psi) [d_hat_u, d_hat_v]^T                                    (H1) the disturbance, NED [N]
    D_bar <- D_bar + (1 - exp(-h / T_D)) (D - D_bar)                   (H2) its steady part
    e = p_t - p,   p_dot = R(psi) [u, v]^T                             (H3) [m], [m/s]
    v_d = sat_V(omega / (2 zeta) e)                                    (H4) the approach velocity [m/s]
    F   = -D     + 2 zeta omega m11 (v_d - p_dot)                      (H5) the force wanted, NED [N]
    F_s = -D_bar + 2 zeta omega m11 (v_d - p_dot)                      (H6) its steady part: where the bow goes
    psi_d -> atan2(F_s,e, F_s,n), at most PSI_RATE [rad/s]; held below F_MIN_N;
             with no steady push (|D_bar| < D_MIN_N), the nearer end of that axis (bow or stern)   (H7)
    tau_u = sat(F_n cos psi + F_e sin psi), its sign kept until the other exceeds F_HYST_N       (H8) [N]
    tau_r = -(m11 - m22) u v + d33 r - d_hat_r - m33 (w^2 z + 2 w r),  z = wrap(psi - psi_d)    (H9) [N m]

Unsaturated, (H4)-(H5) are a critically damped (zeta = 1) position loop of omega [rad/s] on the surge mass with
the estimated disturbance fed forward: at rest on the point F = -D, so the bow turns into the steady push and
the thrust equals it (weathervaning). The bow follows the low-passed push (H6), so that gusts do not swing it.
(H8)'s hysteresis keeps the thrust from chattering between ahead and astern: in a steady current it stays
ahead; ArduPilot's LOITER reversed 17 times a minute (docs/performance.md). A disturbance fixed to the body (the
paper's d = 2 sin(0.5 t + ...) on every axis) turns with the boat, and the bow goes round after it: held within
0.3 m, the paper's hull turns about 45 rad a minute (docs/performance.md, "Holding station"). (H9) is (28)'s
model part with a second-order heading loop of w = HEADING_OMEGA.
F_MIN_N, D_MIN_N and F_HYST_N are forces of the size of a small boat's (the paper's hull, a BlueBoat).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from autopilot.angles import wrap
from autopilot.heading import hold_heading

OMEGA = 0.5  # [rad/s] omega of (H4)-(H6): the position loop, below the heading loop's HEADING_OMEGA
ZETA = 1.0  # zeta of (H4)-(H6)
APPROACH_MPS = 0.5  # [m/s] V of (H4): the fastest the boat is asked to close on its point
T_D_S = 5.0  # [s] T_D of (H2)
F_MIN_N = 0.1  # [N] (H7): below this steady force the bow is held
D_MIN_N = 0.3  # [N] (H7): below this steady push there is nothing to weathervane into
PSI_RATE = 2.0  # [rad/s] (H7): how fast psi_d may turn
F_HYST_N = 0.5  # [N] (H8): the hysteresis between ahead and astern
HEADING_OMEGA = 2.5  # [rad/s] w of (H9)


def ned(c: float, s: float, f_u: float, f_v: float) -> tuple[float, float]:
    """(H1): a body-frame force (surge f_u, sway f_v [N]) at a heading psi given as c = cos psi, s = sin psi,
    north and east [N]."""
    return c * f_u - s * f_v, s * f_u + c * f_v


@dataclass(frozen=True)
class StationDiag:
    """One tick's figures: the distance to the point [m], psi_d [rad], D_bar NED [N], the thrust's sense."""

    distance: float
    psi_d: float
    D_n: float
    D_e: float
    ahead: bool


class StationKeeper:
    """(H1)-(H9) for one hull and one point (x_t, y_t) [m]: ``step`` a state, get (tau_u [N], tau_r [N m])."""

    def __init__(self, m11: float, m22: float, m33: float, d33: float, tau_u_max: float, tau_r_max: float,
                 x_t: float, y_t: float, psi0: float, d_hat0: tuple[float, ...] = (0.0, 0.0)) -> None:
        """psi0 [rad] the heading held first; d_hat0 the observer's estimate then (body frame [N]): D_bar's start."""
        self.m11, self.m22, self.m33, self.d33 = m11, m22, m33, d33
        self.tau_u_max, self.tau_r_max = tau_u_max, tau_r_max
        self.x_t, self.y_t = x_t, y_t
        self.psi_d = psi0
        self.D_n, self.D_e = D0 = ned(math.cos(psi0), math.sin(psi0), d_hat0[0], d_hat0[1])
        self.ahead = True
        self.reversals = 0  # ahead/astern changes of (H8)
        self.diag = StationDiag(0.0, psi0, D0[0], D0[1], True)

    def step(self, x: float, y: float, psi: float, u: float, v: float, r: float, d_hat: tuple[float, ...] | list,
             h: float) -> tuple[float, float]:
        """One tick on the state (NED [m], [rad], body [m/s], [rad/s]) with the observer's d_hat, h [s] since the
        last one (0: the same state again)."""
        h = max(h, 0.0)
        c, s = math.cos(psi), math.sin(psi)
        D_n, D_e = ned(c, s, d_hat[0], d_hat[1])  # (H1)
        a = 1.0 - math.exp(-h / T_D_S)  # (H2)
        self.D_n += a * (D_n - self.D_n)
        self.D_e += a * (D_e - self.D_e)
        e_n, e_e = self.x_t - x, self.y_t - y  # (H3)
        k = OMEGA / (2.0 * ZETA)
        v_n, v_e = k * e_n, k * e_e  # (H4)
        speed = math.hypot(v_n, v_e)
        if speed > APPROACH_MPS:
            v_n, v_e = v_n * APPROACH_MPS / speed, v_e * APPROACH_MPS / speed
        g = 2.0 * ZETA * OMEGA * self.m11
        pd_n, pd_e = g * (v_n - (u * c - v * s)), g * (v_e - (u * s + v * c))
        F_n, F_e = pd_n - D_n, pd_e - D_e  # (H5)
        Fs_n, Fs_e = pd_n - self.D_n, pd_e - self.D_e  # (H6)
        if math.hypot(Fs_n, Fs_e) >= F_MIN_N:  # (H7)
            want = math.atan2(Fs_e, Fs_n)
            if math.hypot(self.D_n, self.D_e) < D_MIN_N and abs(wrap(want - self.psi_d)) > 0.5 * math.pi:
                want = wrap(want + math.pi)
            turn = wrap(want - self.psi_d)
            most = PSI_RATE * h
            self.psi_d = wrap(self.psi_d + max(-most, min(most, turn)))
        along = F_n * c + F_e * s  # (H8)
        if (self.ahead and along < -F_HYST_N) or (not self.ahead and along > F_HYST_N):
            self.ahead = not self.ahead
            self.reversals += 1
        tau_u = min(self.tau_u_max, max(0.0, along)) if self.ahead else max(-self.tau_u_max, min(0.0, along))
        tau_r = hold_heading(psi, r, u, v, self.psi_d, self.m11, self.m22, self.m33, self.d33, d_hat[2],
                             self.tau_r_max, HEADING_OMEGA)  # (H9)
        self.diag = StationDiag(math.hypot(e_n, e_e), self.psi_d, self.D_n, self.D_e, self.ahead)
        return tau_u, tau_r
