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

from mission.schema import Vessel

EPS_S = 1e-9  # [s] a command starting this close to a time counts as acting at it


class Predictor:
    def __init__(self, vessel: Vessel, max_step_s: float = 0.005) -> None:
        self.p = vessel
        self.max_step_s = max_step_s
        self.commands: deque[tuple[float, float, float]] = deque()  # (t from which it acts [s], tau_u, tau_r)

    def sent(self, t_act: float, tau_u: float, tau_r: float) -> None:
        """A command that acts from t_act [s] (vehicle time) until the next one."""
        self.commands.append((t_act, tau_u, tau_r))

    def predict(self, t_m: float, state: tuple[float, float, float, float, float, float], t_a: float,
                d_hat: tuple[float, float, float]) -> tuple[float, float, float, float, float, float]:
        """The state (x, y, psi, u, v, r) at t_a [s], from the one measured at t_m, under the commands sent."""
        cmds = self.commands
        while len(cmds) > 1 and cmds[1][0] <= t_m + EPS_S:
            cmds.popleft()  # superseded before this measurement: stamps only grow, so never needed again
        if not t_a > t_m:
            return state
        p = self.p
        m11, m22, m33, d11, d22, d33 = p.m11, p.m22, p.m33, p.d11, p.d22, p.d33
        du, dv, dr = d_hat
        cos, sin = math.cos, math.sin

        def f(s: tuple[float, ...], tu: float, tr: float) -> tuple[float, ...]:
            _, _, ps, uu, vv, rr = s
            c, sn = cos(ps), sin(ps)
            return (uu * c - vv * sn, uu * sn + vv * c, rr,
                    (m22 * vv * rr - d11 * uu + tu + du) / m11,
                    (-m11 * uu * rr - d22 * vv + dv) / m22,
                    ((m11 - m22) * uu * vv - d33 * rr + tr + dr) / m33)

        def integrate(s: tuple[float, ...], a: float, b: float, tu: float, tr: float) -> tuple[float, ...]:
            n = max(1, math.ceil((b - a) / self.max_step_s - 1e-9))
            h = (b - a) / n
            for _ in range(n):
                k1 = f(s, tu, tr)
                k2 = f(tuple(q + 0.5 * h * k for q, k in zip(s, k1, strict=True)), tu, tr)
                k3 = f(tuple(q + 0.5 * h * k for q, k in zip(s, k2, strict=True)), tu, tr)
                k4 = f(tuple(q + h * k for q, k in zip(s, k3, strict=True)), tu, tr)
                s = tuple(q + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
                          for q, a1, a2, a3, a4 in zip(s, k1, k2, k3, k4, strict=True))
            return s

        # piece by piece, each under the command acting then (zero thrust before the first one)
        s: tuple[float, ...] = state
        start, tau = t_m, (0.0, 0.0)
        for t0, tu, tr in cmds:
            if t0 >= t_a:
                break
            if t0 > start + EPS_S:
                s = integrate(s, start, t0, *tau)
                start = t0
            tau = (tu, tr)
        s = integrate(s, start, t_a, *tau)
        return s  # type: ignore[return-value]
