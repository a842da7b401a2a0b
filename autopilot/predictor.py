"""Latency compensation: the measured state, predicted forward to the time the command will act.

A state stamped t_m reaches the laws late; the command computed on it acts from t_a = t_m + age + the
output delay. Run on the stale state, the paper's laws fall into a limit cycle at their torque limit from
40 ms on (README, "How real the simulated boat is"). Here the state is carried forward from t_m to t_a
through the nominal model (1)-(2) of ``[vessel]``, with the observer's d_hat held and the commands
already sent in that interval, in their order (zero-order hold), in RK4 steps of at most ``max_step_s``.
The laws then run at t_a on the predicted state, so their time base is the time the command acts.

Pure: no I/O. The loop (or asv-sim) records each command with the time it starts to act
(:meth:`Predictor.sent`) and asks for the state at t_a (:meth:`Predictor.predict`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator

from mission.schema import Vessel

_NAN6 = (math.nan,) * 6
EPS_S = 1e-9  # [s] a command starting this close to a time counts as acting at it


def _lagged(a: float, c: float, dt: float, T: float) -> float:
    """The force dt [s] after a command c replaced a force a, through a first-order lag of T [s] (0: at once)."""
    return c + (a - c) * math.exp(-dt / T) if T > 0.0 else c


def _lag_mean(a: float, c: float, dt: float, T: float) -> float:
    """The integral over dt [s] of that force."""
    return c * dt + (a - c) * T * -math.expm1(-dt / T) if T > 0.0 else c * dt


class Predictor:
    """The commands and when each acts; from them, the force on the hull and the state it leads to.

    tau_u_lag_s, tau_r_lag_s [s]: the autopilot's model of its actuators, a first-order lag from the command
    to the force (0: the force is the command, at once). The force at the oldest time still needed is kept
    in ``act`` and carried forward as commands are superseded."""

    def __init__(self, vessel: Vessel, max_step_s: float = 0.005, tau_u_lag_s: float = 0.0,
                 tau_r_lag_s: float = 0.0) -> None:
        self.p = vessel
        self.max_step_s = max_step_s
        self.lag = (tau_u_lag_s, tau_r_lag_s)
        self.lagged = tau_u_lag_s > 0.0 or tau_r_lag_s > 0.0
        self.commands: deque[tuple[float, float, float]] = deque()  # (t from which it acts [s], tau_u, tau_r)
        self.t_ref: float | None = None  # the time ``act`` refers to
        self.act = (0.0, 0.0)  # the force on the hull at t_ref [N, N m] (with lags)

    def sent(self, t_act: float, tau_u: float, tau_r: float) -> None:
        """A command that acts from t_act [s] (vehicle time) until the next one."""
        self.commands.append((t_act, tau_u, tau_r))

    def _pieces(self, a: float, b: float) -> Iterator[tuple[float, float, tuple[float, float]]]:
        """(start, end, command) of the commands acting over [a, b], in order (zero before the first)."""
        start, tau = a, (0.0, 0.0)
        for t0, tu, tr in self.commands:
            if t0 >= b - EPS_S:
                break
            if t0 > start + EPS_S:
                yield start, t0, tau
                start = t0
            tau = (tu, tr)
        yield start, b, tau

    def _prune(self, t: float) -> None:
        if self.lagged and self.t_ref is not None and t > self.t_ref:
            (Tu, Tr), (fu, fr) = self.lag, self.act
            for a, b, (cu, cr) in self._pieces(self.t_ref, t):
                fu, fr = _lagged(fu, cu, b - a, Tu), _lagged(fr, cr, b - a, Tr)
            self.act = (fu, fr)
        if self.t_ref is None or t > self.t_ref:
            self.t_ref = t
        cmds = self.commands
        while len(cmds) > 1 and cmds[1][0] <= t + EPS_S:
            cmds.popleft()  # superseded before t: times only grow, so never needed again

    def mean_command(self, a: float, b: float) -> tuple[float, float]:
        """The mean force (tau_u, tau_r) on the hull over [a, b] [s] (zero before the first command; through the
        actuator lags): what the observer's held-command step (8)-(10) integrates over that interval. One
        command over all of it, without lags, is returned as it is (no rounding)."""
        self._prune(a)
        if not b > a:
            return self.act if self.lagged else next(self._pieces(a, a))[2]
        if not self.lagged:
            pieces = list(self._pieces(a, b))
            if len(pieces) == 1:
                return pieces[0][2]
            su = sum((e - s0) * c[0] for s0, e, c in pieces)
            sr = sum((e - s0) * c[1] for s0, e, c in pieces)
            return su / (b - a), sr / (b - a)
        (Tu, Tr), (fu, fr) = self.lag, self.act
        su = sr = 0.0
        for s0, e, (cu, cr) in self._pieces(a, b):
            su += _lag_mean(fu, cu, e - s0, Tu)
            sr += _lag_mean(fr, cr, e - s0, Tr)
            fu, fr = _lagged(fu, cu, e - s0, Tu), _lagged(fr, cr, e - s0, Tr)
        return su / (b - a), sr / (b - a)

    def predict(self, t_m: float, state: tuple[float, float, float, float, float, float], t_a: float,
                d_hat: tuple[float, float, float]) -> tuple[float, float, float, float, float, float]:
        """The state (x, y, psi, u, v, r) at t_a [s], from the one measured at t_m, under the commands sent."""
        self._prune(t_m)
        if not t_a > t_m:
            return state
        p = self.p
        m11, m22, m33, d11, d22, d33 = p.m11, p.m22, p.m33, p.d11, p.d22, p.d33
        du, dv, dr = d_hat
        cos, sin = math.cos, math.sin

        def f(s: tuple[float, ...], tu: float, tr: float) -> tuple[float, ...]:
            _, _, ps, uu, vv, rr = s
            if not -1e15 < ps < 1e15:  # blown up (an absurd hull: m22 = 1e9 kg): NaN on, as a non-finite state
                return _NAN6         # is, which the divergence rules then stop; cos(inf) would raise instead
            c, sn = cos(ps), sin(ps)
            return (uu * c - vv * sn, uu * sn + vv * c, rr,
                    (m22 * vv * rr - d11 * uu + tu + du) / m11,
                    (-m11 * uu * rr - d22 * vv + dv) / m22,
                    ((m11 - m22) * uu * vv - d33 * rr + tr + dr) / m33)

        Tu, Tr = self.lag

        def integrate(s: tuple[float, ...], a: float, b: float, cu: float, cr: float,
                      fu: float, fr: float) -> tuple[float, ...]:
            n = max(1, math.ceil((b - a) / self.max_step_s - 1e-9))
            h = (b - a) / n
            for j in range(n):
                if self.lagged:  # the force at the step's start, middle and end
                    t0 = j * h
                    tu0, tr0 = _lagged(fu, cu, t0, Tu), _lagged(fr, cr, t0, Tr)
                    tu1, tr1 = _lagged(fu, cu, t0 + 0.5 * h, Tu), _lagged(fr, cr, t0 + 0.5 * h, Tr)
                    tu2, tr2 = _lagged(fu, cu, t0 + h, Tu), _lagged(fr, cr, t0 + h, Tr)
                else:
                    tu0 = tu1 = tu2 = cu
                    tr0 = tr1 = tr2 = cr
                k1 = f(s, tu0, tr0)
                k2 = f(tuple(q + 0.5 * h * k for q, k in zip(s, k1, strict=True)), tu1, tr1)
                k3 = f(tuple(q + 0.5 * h * k for q, k in zip(s, k2, strict=True)), tu1, tr1)
                k4 = f(tuple(q + h * k for q, k in zip(s, k3, strict=True)), tu2, tr2)
                s = tuple(q + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                          for q, a1, a2, a3, a4 in zip(s, k1, k2, k3, k4, strict=True))
            return s

        # piece by piece, each under the command acting then (zero thrust before the first one)
        s: tuple[float, ...] = state
        fu, fr = self.act
        for a, b, (cu, cr) in self._pieces(t_m, t_a):
            s = integrate(s, a, b, cu, cr, fu, fr)
            fu, fr = _lagged(fu, cu, b - a, Tu), _lagged(fr, cr, b - a, Tr)
        return s  # type: ignore[return-value]
