"""The disturbance the water and wind put on the hull: d = [d_u, d_v, d_r].

Body frame; d_u, d_v [N], d_r [N m]. Three parts, summed:

- formulas in t from the mission (the paper's Section 5 uses sinusoids);
- a constant current (north, east) [m/s] over ground. The 3-DOF model (2) has
  no relative velocity, so the current enters as the linear damping of the
  water moving past the hull: d_current = [d11 u_c, d22 v_c, 0] with
  [u_c, v_c] = R(psi)^T [V_n, V_e]. A boat at rest drifts until its
  over-ground velocity matches the current, the behaviour users expect;
  Coriolis terms of the relative motion are neglected (documented choice);
- first-order Gauss-Markov gusts b_dot = -b / tau_s + w per axis, generated
  exactly on a fixed knot grid from a seeded generator and interpolated
  linearly between knots, so a run repeats for a given seed whatever the
  controller rate.

Time is passed in; nothing here reads a clock.
"""

from __future__ import annotations

import math

import numpy as np

from mission.expr import evaluate_array
from mission.schema import Disturbance, Vessel
from sitl.rk4 import current_force

GUST_KNOT_S = 0.01  # gust knot spacing [s]; independent of the controller rate


class GaussMarkovGust:
    """Seeded first-order Gauss-Markov process on three axes.

    Exact discretization on knots t_k = k * GUST_KNOT_S:
    b_{k+1} = a b_k + sigma sqrt(1 - a^2) n_k, a = exp(-dt / tau_s),
    n_k ~ N(0, 1); b_0 ~ N(0, sigma^2) (stationary start).
    """

    def __init__(self, sigma: tuple[float, float, float], tau_s: float, seed: int) -> None:
        self.sigma = np.asarray(sigma, dtype=float)
        self.a = math.exp(-GUST_KNOT_S / tau_s)
        self._rng = np.random.default_rng(seed)
        first = self.sigma * self._rng.standard_normal(3)
        self._knots = first[None, :]  # the knots, for at()
        self._list: list[list[float]] = []  # the same as Python floats, for a call (made as calls need them)
        self._extend(4096)

    def _extend(self, n_new: int) -> None:
        """Append n_new knots: the AR(1) recursion run as a linear filter, in one go."""
        from scipy.signal import lfilter  # here, not at the top: importing scipy.signal takes a second or more,
        # which every vehicle process paid at start-up whether its mission had gusts or not
        noise = self._rng.standard_normal((n_new, 3)) * (self.sigma * math.sqrt(1.0 - self.a * self.a))
        prev = self._knots[-1]
        out, _ = lfilter([1.0], [1.0, -self.a], noise, axis=0, zi=(self.a * prev)[None, :])
        self._knots = np.concatenate([self._knots, out])

    def __call__(self, t: float) -> tuple[float, float, float]:
        s = t / GUST_KNOT_S
        k = int(s)
        if k + 1 >= len(self._knots):
            self._extend(max(len(self._knots), k + 2 - len(self._knots)))
        if k + 1 >= len(self._list):  # a compiled run's campaign never calls: it need not pay for the lists
            self._list.extend(self._knots[len(self._list):].tolist())
        f = s - k
        a, b = self._list[k], self._list[k + 1]
        return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), a[2] + f * (b[2] - a[2]))

    def at(self, ts: np.ndarray) -> np.ndarray:
        """The gust at every time of ts (t >= 0), shape (len(ts), 3): the same numbers as calling it at each."""
        s = ts / GUST_KNOT_S
        k = s.astype(np.int64)
        top = int(k.max(initial=0)) + 2
        if top > len(self._knots):
            self._extend(max(len(self._knots), top - len(self._knots)))
        f = (s - k)[:, None]
        a, b = self._knots[k], self._knots[k + 1]
        return a + f * (b - a)


class Environment:
    """d(t, psi) = formulas(t) + current(psi) + gust(t), body frame."""

    def __init__(self, disturbance: Disturbance, vessel: Vessel) -> None:
        self._fu = disturbance.d_u
        self._fv = disturbance.d_v
        self._fr = disturbance.d_r
        self._cn = disturbance.current.north
        self._ce = disturbance.current.east
        self._has_current = self._cn != 0.0 or self._ce != 0.0
        self._d11 = vessel.d11
        self._d22 = vessel.d22
        g = disturbance.gust
        self._gust = (
            GaussMarkovGust((g.sigma_u, g.sigma_v, g.sigma_r), g.tau_s, g.seed)
            if (g.sigma_u or g.sigma_v or g.sigma_r)
            else None
        )

    def __call__(self, t: float, psi: float) -> tuple[float, float, float]:
        """NaN where the formulas cannot be evaluated (1/0 at that t, cos of an infinite heading): the state
        then goes non-finite and the run ends as diverged, not with a traceback."""
        try:
            return self._evaluate(t, psi)
        except (ValueError, OverflowError, ZeroDivisionError):
            return math.nan, math.nan, math.nan

    def _evaluate(self, t: float, psi: float) -> tuple[float, float, float]:
        du, dv, dr = self._fu.f(t), self._fv.f(t), self._fr.f(t)
        if self._has_current:
            c_u, c_v = current_force(self._d11, self._d22, self._cn, self._ce, math.cos(psi), math.sin(psi))
            du += c_u
            dv += c_v
        if self._gust is not None:
            gu, gv, gr = self._gust(t)
            du += gu
            dv += gv
            dr += gr
        return du, dv, dr

    def at(self, ts: np.ndarray, psis: np.ndarray) -> np.ndarray:
        """d at every (t, psi) of ts and psis, shape (len(ts), 3): the same numbers as calling it at each (the
        formulas, then the current, then the gust, summed in __call__'s order)."""
        return self._summed(ts, psis)

    def time_part(self, ts: np.ndarray) -> np.ndarray:
        """formulas(t) + gust(t) at every time of ts, shape (len(ts), 3): d without the current, which
        :func:`current_terms` gives for the integrator to add at each stage's heading. A time where a formula
        cannot be evaluated is a row of NaN, as in __call__."""
        return self._summed(ts, None)

    def _summed(self, ts: np.ndarray, psis: np.ndarray | None) -> np.ndarray:
        """The formulas at ts, the current at psis (none if None), then the gust; a row of NaN where a formula
        cannot be evaluated."""
        with np.errstate(all="ignore"):
            out = np.empty((len(ts), 3))
            for i, f in enumerate((self._fu, self._fv, self._fr)):
                out[:, i] = evaluate_array(f.tree, ts)
            if psis is not None and self._has_current:
                forces = np.array([current_force(self._d11, self._d22, self._cn, self._ce, math.cos(p), math.sin(p))
                                   for p in np.asarray(psis, dtype=float).tolist()])
                out[:, :2] += forces
            if self._gust is not None:
                out += self._gust.at(ts)
            bad = ~np.isfinite(out).all(axis=1)
        if bad.any():
            out[bad] = math.nan
        return out

    @property
    def current_terms(self) -> tuple[float, float, float, float]:
        """(d11, d22, V_n [m/s], V_e [m/s]): the current's part of d is
        [d11 (cos psi V_n + sin psi V_e), d22 (-sin psi V_n + cos psi V_e), 0]."""
        return (self._d11, self._d22, self._cn, self._ce) if self._has_current else (0.0, 0.0, 0.0, 0.0)

    @property
    def depends_on_heading(self) -> bool:
        return self._has_current
