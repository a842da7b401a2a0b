"""The paper's underactuated 3-DOF surface vessel, eq. (1)-(2), and its integrator.

State (x, y, psi, u, v, r): position [m] in local NED (x north, y east),
heading psi [rad] from north, clockwise positive; body-frame surge u and sway
v [m/s] and yaw rate r [rad/s]. Inputs tau_u [N] and tau_r [N m]; no sway
force (underactuated).

    x_dot   = u cos psi - v sin psi                          (1)
    y_dot   = u sin psi + v cos psi
    psi_dot = r
    m11 u_dot = m22 v r - d11 u + tau_u + d_u                (2)
    m22 v_dot = -m11 u r - d22 v + d_v
    m33 r_dot = (m11 - m22) u v - d33 r + tau_r + d_r

:class:`VesselSim` advances the state by a controller period with the
command held (zero-order hold), in fixed RK4 sub-steps of at most
``max_substep_s``. Simulated time advances only by the dt passed in: no wall
clock, so runs repeat exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from mission.schema import Vessel
from sitl.environment import Environment


@dataclass(slots=True)
class VesselState:
    x: float
    y: float
    psi: float
    u: float
    v: float
    r: float

    def as_tuple(self) -> tuple[float, float, float, float, float, float]:
        return (self.x, self.y, self.psi, self.u, self.v, self.r)

    def is_finite(self) -> bool:
        return all(math.isfinite(s) for s in self.as_tuple())


def derivatives(
    p: Vessel, s: tuple[float, ...], tau_u: float, tau_r: float, d: tuple[float, float, float]
) -> tuple[float, float, float, float, float, float]:
    """The right-hand side of (1)-(2); reference form, used by tests."""
    _x, _y, psi, u, v, r = s
    c, sn = math.cos(psi), math.sin(psi)
    return (
        u * c - v * sn,
        u * sn + v * c,
        r,
        (p.m22 * v * r - p.d11 * u + tau_u + d[0]) / p.m11,
        (-p.m11 * u * r - p.d22 * v + d[1]) / p.m22,
        ((p.m11 - p.m22) * u * v - p.d33 * r + tau_r + d[2]) / p.m33,
    )


class VesselSim:
    """Fixed-step RK4 of (1)-(2) with the command held between controller samples.

    ``vessel`` is the hull integrated: a :class:`mission.schema.Plant` (the mission's ``[plant]``, the true
    hull; a Vessel with more) or a :class:`mission.schema.Vessel`. A plant with quadratic damping
    (Fossen's -d_q |u| u terms added to (2)) or thruster lags (tau_dot = (tau_cmd - tau) / T, states of
    their own) is integrated with the same RK4 over the extended state; without them, with exactly the
    code of (1)-(2).
    """

    def __init__(
        self, vessel: Vessel, environment: Environment, start: VesselState, max_substep_s: float = 0.002
    ) -> None:
        if not 0.0 < max_substep_s <= 0.002:
            raise ValueError(f"max_substep_s must be in (0, 0.002] s, got {max_substep_s!r}")
        self.p = vessel
        self.env = environment
        self.state = start
        self.max_substep_s = max_substep_s
        self.t = 0.0
        self.d_start = (0.0, 0.0, 0.0)  # the true disturbance at the start of the last advance()
        self._prepared: tuple[float, float, list[tuple[float, float, float]]] | None = None
        self.tau_applied = (0.0, 0.0)
        self.nonlinear = bool(getattr(vessel, "nonlinear", False))
        self.tau_act = (0.0, 0.0)  # the thrusters' actual force [N, N m] (with lags; else the command)

    def disturbance(self) -> tuple[float, float, float]:
        """The true disturbance at the current time and state (for evaluation)."""
        return self.env(self.t, self.state.psi)

    def saturate(self, tau_u: float, tau_r: float) -> tuple[float, float]:
        """Physical actuator limits: |tau_u| <= tau_u_max, |tau_r| <= tau_r_max."""
        um, rm = self.p.tau_u_max, self.p.tau_r_max
        return (min(max(tau_u, -um), um), min(max(tau_r, -rm), rm))

    def _substeps(self, dt: float) -> tuple[int, float]:
        n = max(1, math.ceil(dt / self.max_substep_s - 1e-9))
        return n, dt / n

    def prepare(self, dt: float) -> None:
        """Evaluate the next advance(dt)'s disturbance samples now, off the critical path.

        A vehicle process calls this while it waits for the command. It applies
        only where the disturbance is a function of time alone (no current);
        advance() uses the samples if they match its t and dt, and computes
        them itself otherwise. Same numbers either way.
        """
        if self.env.depends_on_heading:
            return
        n, h = self._substeps(dt)
        t0, env = self.t, self.env
        self._prepared = (t0, dt, [env(t0 + 0.5 * k * h, 0.0) for k in range(2 * n + 1)])

    def advance(self, tau_u: float, tau_r: float, dt: float) -> None:
        """Integrate over dt [s] with (tau_u, tau_r) held; t becomes t + dt."""
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        tau_u, tau_r = self.saturate(tau_u, tau_r)
        self.tau_applied = (tau_u, tau_r)
        n, h = self._substeps(dt)
        env = self.env
        x, y, psi, u, v, r = self.state.as_tuple()
        t0 = self.t
        heading_dependent = env.depends_on_heading
        prepared = self._prepared
        self._prepared = None
        if prepared is not None and prepared[0] == t0 and prepared[1] == dt:
            samples = prepared[2]  # d at t0 + j h / 2, j = 0 .. 2n
        elif heading_dependent:
            samples = None
        else:
            samples = [env(t0 + 0.5 * j * h, 0.0) for j in range(2 * n + 1)]
        d4 = samples[0] if samples is not None else env(t0, psi)
        self.d_start = d4
        try:
            if self.nonlinear:
                x, y, psi, u, v, r = self._rk4_plant(n, h, t0, samples, d4, x, y, psi, u, v, r, tau_u, tau_r)
            else:
                x, y, psi, u, v, r = self._rk4(n, h, t0, samples, d4, x, y, psi, u, v, r, tau_u, tau_r)
                self.tau_act = (tau_u, tau_r)
        except (ValueError, OverflowError):  # cos() of an infinite heading: the state is no longer a state
            x = y = psi = u = v = r = math.nan
        self.state = VesselState(x, y, psi, u, v, r)
        self.t = t0 + dt

    def _rk4_plant(self, n: int, h: float, t0: float, samples: list | None, d4: tuple[float, float, float],
                   x: float, y: float, psi: float, u: float, v: float, r: float, tau_u: float,
                   tau_r: float) -> tuple[float, float, float, float, float, float]:
        """RK4 of (1)-(2) with quadratic damping and thruster lags; the lag states persist in tau_act."""
        p, env = self.p, self.env
        m11, m22, m33 = p.m11, p.m22, p.m33
        d11, d22, d33 = p.d11, p.d22, p.d33
        q11, q22, q33 = p.d11_q, p.d22_q, p.d33_q  # type: ignore[union-attr]
        lag_u, lag_r = p.tau_u_lag_s, p.tau_r_lag_s  # type: ignore[union-attr]
        m12 = m11 - m22
        cos, sin = math.cos, math.sin
        heading_dependent = env.depends_on_heading
        fu, fr = self.tau_act

        def rhs(t: float, s: tuple[float, ...], d: tuple[float, float, float]) -> tuple[float, ...]:
            _, _, ps, uu, vv, rr, a_u, a_r = s
            c, sn = cos(ps), sin(ps)
            force_u = a_u if lag_u > 0.0 else tau_u
            force_r = a_r if lag_r > 0.0 else tau_r
            return (uu * c - vv * sn, uu * sn + vv * c, rr,
                    (m22 * vv * rr - d11 * uu - q11 * abs(uu) * uu + force_u + d[0]) / m11,
                    (-m11 * uu * rr - d22 * vv - q22 * abs(vv) * vv + d[1]) / m22,
                    (m12 * uu * vv - d33 * rr - q33 * abs(rr) * rr + force_r + d[2]) / m33,
                    (tau_u - a_u) / lag_u if lag_u > 0.0 else 0.0,
                    (tau_r - a_r) / lag_r if lag_r > 0.0 else 0.0)

        st = (x, y, psi, u, v, r, fu, fr)
        for k in range(n):
            t = t0 + k * h
            if samples is not None:
                da, dm, db = samples[2 * k], samples[2 * k + 1], samples[2 * k + 2]
            else:
                da = env(t, st[2]) if k else d4
            k1 = rhs(t, st, da)
            s2 = tuple(a + 0.5 * h * b for a, b in zip(st, k1, strict=True))
            if samples is None:
                dm = env(t + 0.5 * h, s2[2])
            k2 = rhs(t + 0.5 * h, s2, dm)
            s3 = tuple(a + 0.5 * h * b for a, b in zip(st, k2, strict=True))
            if samples is None:
                dm = env(t + 0.5 * h, s3[2]) if heading_dependent else dm
            k3 = rhs(t + 0.5 * h, s3, dm)
            s4 = tuple(a + h * b for a, b in zip(st, k3, strict=True))
            if samples is None:
                db = env(t + h, s4[2])
            k4 = rhs(t + h, s4, db)
            st = tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                       for a, b1, b2, b3, b4 in zip(st, k1, k2, k3, k4, strict=True))
        self.tau_act = (st[6] if lag_u > 0.0 else tau_u, st[7] if lag_r > 0.0 else tau_r)
        return st[0], st[1], st[2], st[3], st[4], st[5]

    def _rk4(self, n: int, h: float, t0: float, samples: list | None, d4: tuple[float, float, float],
             x: float, y: float, psi: float, u: float, v: float, r: float, tau_u: float,
             tau_r: float) -> tuple[float, float, float, float, float, float]:
        """n classical Runge-Kutta steps of h [s] (the paper's eq. (1)), disturbance samples as prepared."""
        p, env = self.p, self.env
        m11, m22, m33 = p.m11, p.m22, p.m33
        d11, d22, d33 = p.d11, p.d22, p.d33
        m12 = m11 - m22
        cos, sin = math.cos, math.sin
        heading_dependent = env.depends_on_heading
        for k in range(n):
            t = t0 + k * h
            th = t + 0.5 * h
            if samples is None:
                d1 = env(t, psi) if k else d4
            else:
                d1 = samples[2 * k]
                dm = samples[2 * k + 1]
                d4 = samples[2 * k + 2]
            # k1
            c, s = cos(psi), sin(psi)
            k1x, k1y, k1p = u * c - v * s, u * s + v * c, r
            k1u = (m22 * v * r - d11 * u + tau_u + d1[0]) / m11
            k1v = (-m11 * u * r - d22 * v + d1[1]) / m22
            k1r = (m12 * u * v - d33 * r + tau_r + d1[2]) / m33
            # k2
            hh = 0.5 * h
            p2, u2, v2, r2 = psi + hh * k1p, u + hh * k1u, v + hh * k1v, r + hh * k1r
            if heading_dependent:
                dm = env(th, p2)
            c, s = cos(p2), sin(p2)
            k2x, k2y, k2p = u2 * c - v2 * s, u2 * s + v2 * c, r2
            k2u = (m22 * v2 * r2 - d11 * u2 + tau_u + dm[0]) / m11
            k2v = (-m11 * u2 * r2 - d22 * v2 + dm[1]) / m22
            k2r = (m12 * u2 * v2 - d33 * r2 + tau_r + dm[2]) / m33
            # k3
            p3, u3, v3, r3 = psi + hh * k2p, u + hh * k2u, v + hh * k2v, r + hh * k2r
            if heading_dependent:
                dm = env(th, p3)
            c, s = cos(p3), sin(p3)
            k3x, k3y, k3p = u3 * c - v3 * s, u3 * s + v3 * c, r3
            k3u = (m22 * v3 * r3 - d11 * u3 + tau_u + dm[0]) / m11
            k3v = (-m11 * u3 * r3 - d22 * v3 + dm[1]) / m22
            k3r = (m12 * u3 * v3 - d33 * r3 + tau_r + dm[2]) / m33
            # k4
            p4, u4, v4, r4 = psi + h * k3p, u + h * k3u, v + h * k3v, r + h * k3r
            if heading_dependent:
                d4 = env(t + h, p4)
            c, s = cos(p4), sin(p4)
            k4x, k4y, k4p = u4 * c - v4 * s, u4 * s + v4 * c, r4
            k4u = (m22 * v4 * r4 - d11 * u4 + tau_u + d4[0]) / m11
            k4v = (-m11 * u4 * r4 - d22 * v4 + d4[1]) / m22
            k4r = (m12 * u4 * v4 - d33 * r4 + tau_r + d4[2]) / m33
            h6 = h / 6.0
            x += h6 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x)
            y += h6 * (k1y + 2.0 * k2y + 2.0 * k3y + k4y)
            psi += h6 * (k1p + 2.0 * k2p + 2.0 * k3p + k4p)
            u += h6 * (k1u + 2.0 * k2u + 2.0 * k3u + k4u)
            v += h6 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v)
            r += h6 * (k1r + 2.0 * k2r + 2.0 * k3r + k4r)
        return x, y, psi, u, v, r
