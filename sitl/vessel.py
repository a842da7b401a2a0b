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

import numpy as np

from mission.schema import Vessel
from sitl.environment import Environment
from sitl.rk4 import HULL_FIELDS, advance_held, rk4_held, start_disturbance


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
    hull; a Vessel with more) or a :class:`mission.schema.Vessel`. Quadratic damping (Fossen's -d_q |u| u
    terms added to (2)) and thruster lags (tau_dot = (tau_cmd - tau) / T, states of their own) are integrated
    by the same RK4 over the extended state: :func:`sitl.rk4.rk4_held`, compiled.

    ``environment`` is an :class:`sitl.environment.Environment`, or any callable ``d(t, psi)`` with a
    ``depends_on_heading`` attribute that is False (a test's constant disturbance). An Environment's time part
    (formulas and gusts) is evaluated for up to ``CHUNK_TICKS`` periods ahead at once, with numpy, while the
    period stays the same; the current is added at each RK4 stage's heading.
    """

    CHUNK_TICKS = 256  # periods of disturbance samples evaluated at once, at most

    def __init__(
        self, vessel: Vessel, environment: Environment, start: VesselState, max_substep_s: float = 0.002
    ) -> None:
        if not 0.0 < max_substep_s <= 0.002:
            raise ValueError(f"max_substep_s must be in (0, 0.002] s, got {max_substep_s!r}")
        self.p = vessel
        self.env = environment
        self.max_substep_s = max_substep_s
        self.t = 0.0
        self._st = np.zeros(8)  # x, y, psi, u, v, r, and the thrusters' actual force (the lag states)
        self.state = start
        if hasattr(environment, "time_part"):
            current = environment.current_terms
        elif environment.depends_on_heading:
            raise TypeError("a heading-dependent disturbance must be an sitl.environment.Environment")
        else:
            current = (0.0, 0.0, 0.0, 0.0)
        self._current = tuple(float(c) for c in current)
        self.hull = np.array([float(getattr(vessel, f, 0.0)) for f in HULL_FIELDS] + list(self._current))
        # disturbance samples: (dt, n, h, the periods' start times, array (periods, 2n + 1, 3)); the row in use
        self._chunk: tuple[float, int, float, list[float], np.ndarray] | None = None
        self._row = 0
        self._last: tuple[np.ndarray, int, float] | None = None  # (samples, row, psi) of the last advance()
        self._grow = 1
        self.tau_applied = (0.0, 0.0)
        self._limits = (vessel.tau_u_max, vessel.tau_r_max)
        # load (or, on a machine's first run, compile) the kernel now, not in the first step of a real-time loop
        rk4_held(self._st.copy(), self.hull, 0.0, 0.0, np.zeros((1, 1, 3)), 0, 0, 0.0)

    @property
    def state(self) -> VesselState:
        return VesselState(*self._st[:6].tolist())

    @state.setter
    def state(self, s: VesselState) -> None:
        self._st[:6] = s.as_tuple()

    @property
    def tau_act(self) -> tuple[float, float]:
        """The thrusters' actual force [N, N m] (with lags; else the command)."""
        lag_u, lag_r = self.hull[9], self.hull[10]
        return (float(self._st[6]) if lag_u > 0.0 else self.tau_applied[0],
                float(self._st[7]) if lag_r > 0.0 else self.tau_applied[1])

    @property
    def d_start(self) -> tuple[float, float, float]:
        """The true disturbance at the start of the last advance(), as integrated."""
        if self._last is None:
            return (0.0, 0.0, 0.0)
        samples, row, psi = self._last
        du, dv, dr = start_disturbance(samples, row, psi, self.hull)
        return (float(du), float(dv), float(dr))

    def disturbance(self) -> tuple[float, float, float]:
        """The true disturbance at the current time and state (for evaluation)."""
        return self.env(self.t, float(self._st[2]))

    def _substeps(self, dt: float) -> tuple[int, float]:
        n = max(1, math.ceil(dt / self.max_substep_s - 1e-9))
        return n, dt / n

    def _samples(self, dt: float) -> tuple[np.ndarray, int, int, float]:
        """(samples, row, n, h): the time part of d at t + j h / 2, j = 0 .. 2n, for the advance(dt) from the
        current t, as a chunk's row. A chunk covers the next periods while dt stays the same (its start times
        accumulate as t does, so they are the same numbers); it grows from 1 to CHUNK_TICKS periods while it
        is used to its end."""
        c, t0 = self._chunk, self.t
        row = self._row + 1
        if c is not None and c[0] == dt and row < len(c[3]) and c[3][row] == t0:
            self._row = row
            return c[4], row, c[1], c[2]
        if not dt > 0.0:
            raise ValueError(f"dt must be > 0, got {dt!r}")
        used_up = c is not None and c[0] == dt and row == len(c[3])
        self._grow = min(self.CHUNK_TICKS, 2 * self._grow) if used_up else 1
        starts = [t0]
        for _ in range(self._grow - 1):
            starts.append(starts[-1] + dt)
        d, n, h = self.time_part(starts, dt)
        self._chunk, self._row = (dt, n, h, starts, d), 0
        return d, 0, n, h

    def time_part(self, starts: list[float] | np.ndarray, dt: float) -> tuple[np.ndarray, int, float]:
        """(samples, n, h) for periods of dt [s] from each start time: the n RK4 sub-steps of h [s] of one period,
        and the time part of the disturbance at t0 + j h / 2, j = 0 .. 2n, as an array (periods, 2n + 1, 3), the
        rows :func:`sitl.rk4.rk4_held` takes."""
        n, h = self._substeps(dt)
        ts = np.asarray(starts)[:, None] + (0.5 * np.arange(2 * n + 1)) * h  # t0 + 0.5 j h, as the RK4 uses it
        env = self.env
        if hasattr(env, "time_part"):
            return env.time_part(ts.ravel()).reshape(len(starts), 2 * n + 1, 3), n, h
        return np.array([[env(t, 0.0) for t in period] for period in ts.tolist()], dtype=float), n, h

    def prepare(self, dt: float) -> None:
        """Evaluate the next advance(dt)'s disturbance samples now, off the critical path: a vehicle process
        calls this while it waits for the command. Same numbers as advance() computing them itself."""
        row = self._samples(dt)[1]
        self._row = row - 1  # advance() takes this row again

    def advance(self, tau_u: float, tau_r: float, dt: float) -> None:
        """Integrate over dt [s] with (tau_u, tau_r) held; t becomes t + dt."""
        d, row, n, h = self._samples(dt)  # raises on a dt that is not > 0
        st = self._st
        self._last = (d, row, float(st[2]))
        self.tau_applied = advance_held(st, self.hull, float(tau_u), float(tau_r), *self._limits, d, row, n, h)
        self.t += dt
