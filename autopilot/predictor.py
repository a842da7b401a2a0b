"""Latency compensation: the measured state, predicted forward to the time the command will act.

A state stamped t_m reaches the laws late; the command computed on it acts from t_a = t_m + age + the
output delay. Run on the stale state, the paper's laws fall into a limit cycle at their torque limit from
40 ms on (docs/performance.md, "The truthful world"). Here the state is carried forward from t_m to t_a
through the nominal model (1)-(2) of ``[vessel]``, with the observer's d_hat held and the commands
already sent in that interval, in their order (zero-order hold), in RK4 steps of at most ``max_step_s``.
The laws then run at t_a on the predicted state, so their time base is the time the command acts.

Pure: no I/O. The loop (or asv-sim) records each command with the time it starts to act
(:meth:`Predictor.sent`) and asks for the state at t_a (:meth:`Predictor.predict`).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Iterator

from mission.schema import Vessel

EPS_S = 1e-9  # [s] a command starting this close to a time counts as acting at it
State = tuple[float, float, float, float, float, float]  # (x, y [m], psi [rad], u, v [m/s], r [rad/s])


def _lagged(a: float, c: float, dt: float, T: float) -> float:
    """The force dt [s] after a command c replaced a force a, through a first-order lag of T [s] (0: at once)."""
    return c + (a - c) * math.exp(-dt / T) if T > 0.0 else c


def _lag_mean(a: float, c: float, dt: float, T: float) -> float:
    """The integral over dt [s] of that force."""
    return c * dt + (a - c) * T * -math.expm1(-dt / T) if T > 0.0 else c * dt


def model_rates(s: State, tu: float, tr: float, hull: tuple) -> State:
    """(1)-(2) of the nominal hull, hull = (m11, m22, m33, d11, d22, d33, d_hat_u, d_hat_v, d_hat_r), under the
    forces tu [N], tr [N m]: the state's time derivative."""
    m11, m22, m33, d11, d22, d33, du, dv, dr = hull
    _, _, ps, uu, vv, rr = s
    if not -1e15 < ps < 1e15:  # blown up (an absurd hull: m22 = 1e9 kg): NaN on, as a non-finite state
        nan = math.nan         # is, which the divergence rules then stop; cos(inf) would raise instead
        return nan, nan, nan, nan, nan, nan
    c, sn = math.cos(ps), math.sin(ps)
    return (uu * c - vv * sn, uu * sn + vv * c, rr,
            (m22 * vv * rr - d11 * uu + tu + du) / m11,
            (-m11 * uu * rr - d22 * vv + dv) / m22,
            ((m11 - m22) * uu * vv - d33 * rr + tr + dr) / m33)


def integrate_piece(s: State, span: float, cu: float, cr: float, fu: float, fr: float, Tu: float, Tr: float,
                    lagged: bool, max_step_s: float, hull: tuple) -> State:
    """The state span [s] on under one command (cu [N], cr [N m]), in RK4 steps of at most max_step_s; lagged:
    the force starts at (fu, fr) and follows the command through the lags Tu, Tr [s] (else it is the command).
    Pure arithmetic on floats and tuples, so that asv-sim runs this very function compiled (Numba)."""
    n = max(1, math.ceil(span / max_step_s - 1e-9))
    h = span / n
    x, y, ps, uu, vv, rr = s
    for j in range(n):
        if lagged:  # the force at the step's start, middle and end
            t0 = j * h
            tu0, tr0 = _lagged(fu, cu, t0, Tu), _lagged(fr, cr, t0, Tr)
            tu1, tr1 = _lagged(fu, cu, t0 + 0.5 * h, Tu), _lagged(fr, cr, t0 + 0.5 * h, Tr)
            tu2, tr2 = _lagged(fu, cu, t0 + h, Tu), _lagged(fr, cr, t0 + h, Tr)
        else:
            tu0 = tu1 = tu2 = cu
            tr0 = tr1 = tr2 = cr
        a1, b1, c1, d1, e1, g1 = model_rates((x, y, ps, uu, vv, rr), tu0, tr0, hull)
        a2, b2, c2, d2, e2, g2 = model_rates((x + 0.5 * h * a1, y + 0.5 * h * b1, ps + 0.5 * h * c1,
                                              uu + 0.5 * h * d1, vv + 0.5 * h * e1, rr + 0.5 * h * g1),
                                             tu1, tr1, hull)
        a3, b3, c3, d3, e3, g3 = model_rates((x + 0.5 * h * a2, y + 0.5 * h * b2, ps + 0.5 * h * c2,
                                              uu + 0.5 * h * d2, vv + 0.5 * h * e2, rr + 0.5 * h * g2),
                                             tu1, tr1, hull)
        a4, b4, c4, d4, e4, g4 = model_rates((x + h * a3, y + h * b3, ps + h * c3, uu + h * d3, vv + h * e3,
                                              rr + h * g3), tu2, tr2, hull)
        w = h / 6.0
        x = x + w * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        y = y + w * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        ps = ps + w * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
        uu = uu + w * (d1 + 2.0 * d2 + 2.0 * d3 + d4)
        vv = vv + w * (e1 + 2.0 * e2 + 2.0 * e3 + e4)
        rr = rr + w * (g1 + 2.0 * g2 + 2.0 * g3 + g4)
    return x, y, ps, uu, vv, rr


class Predictor:
    """The commands and when each acts; from them, the force on the hull and the state it leads to.

    tau_u_lag_s, tau_r_lag_s [s]: the autopilot's model of its actuators, a first-order lag from the command
    to the force (0: the force is the command, at once). The force at the oldest time still needed is kept
    in ``act`` and carried forward as commands are superseded."""

    def __init__(self, vessel: Vessel, max_step_s: float = 0.005, tau_u_lag_s: float = 0.0,
                 tau_r_lag_s: float = 0.0, integrate: Callable[..., State] | None = None) -> None:
        """integrate: :func:`integrate_piece`, or the same function compiled (asv-sim: tools/compiled_loop.py)."""
        self.p = vessel
        self.integrate = integrate or integrate_piece
        self.max_step_s = max_step_s
        self.lag = (tau_u_lag_s, tau_r_lag_s)
        self.lagged = tau_u_lag_s > 0.0 or tau_r_lag_s > 0.0
        self.commands: deque[tuple[float, float, float]] = deque()  # (t from which it acts [s], tau_u, tau_r)
        self.t_ref: float | None = None  # the time ``act`` refers to
        self.act = (0.0, 0.0)  # the force on the hull at t_ref [N, N m] (with lags)

    def sent(self, t_act: float, tau_u: float, tau_r: float) -> None:
        """A command that acts from t_act [s] (vehicle time) until the next one."""
        self.commands.append((t_act, tau_u, tau_r))

    def rewind(self, t: float, h: float) -> None:
        """The vehicle's clock is behind the time the commands were taken to act at: a fresh state's command acts
        at t [s], and the last command was recorded as acting at or after it. The commands recorded from t on
        acted earlier than thought (each when it arrived): the last is taken to act from t - h (one period, h [s],
        before the next one), or from the latest command before t if that is later, which it then replaces; the
        ones between, superseded within the stall, drop out."""
        cmds = self.commands
        if not cmds or cmds[-1][0] < t:
            return
        _, tu, tr = cmds.pop()
        while cmds and cmds[-1][0] >= t:
            cmds.pop()
        start = t - h
        if cmds and cmds[-1][0] >= start:
            start = cmds.pop()[0]
        cmds.append((start, tu, tr))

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
        hull = (p.m11, p.m22, p.m33, p.d11, p.d22, p.d33, *d_hat)
        Tu, Tr = self.lag
        # piece by piece, each under the command acting then (zero thrust before the first one)
        s: tuple[float, ...] = state
        fu, fr = self.act
        for a, b, (cu, cr) in self._pieces(t_m, t_a):
            s = self.integrate(s, b - a, cu, cr, fu, fr, Tu, Tr, self.lagged, self.max_step_s, hull)
            fu, fr = _lagged(fu, cu, b - a, Tu), _lagged(fr, cr, b - a, Tr)
        return s  # type: ignore[return-value]
