"""When a closed-loop run is declared diverged: one set of rules for asv-sim and the autopilot process.

A run has diverged, and stops with exit code 3, when

- the measured state is not finite;
- the surge speed u is <= 0 once the boat has moved forward (u > U_MOVING):
  LOS guidance (12) needs u > 0 (beta = atan(v / u)). A boat that starts
  at rest (a real boat, ArduPilot) is not diverged before it gets going;
- the path error |x_e| or |y_e| (4) is past ``[run] max_cross_track_m``;
- or the command is not finite.

Flying ``[[maneuver]]`` (open loop, autopilot/maneuver.py) only the first and the last apply: the laws beside
the program steer nothing, and a hull braking in a turning circle or drifting off the line is the point.

Pure: the caller decides what to do (asv-sim raises, the autopilot hands
back). Units: m, m/s, s, N, N m.
"""

from __future__ import annotations

import math

U_MOVING = 0.1  # [m/s] the boat counts as under way above this surge speed (guidance's u floor)


class Divergence:
    """The divergence rules with the one piece of memory they need (whether the boat has got under way)."""

    def __init__(self, max_cross_track_m: float, open_loop: bool = False) -> None:
        self.bound = max_cross_track_m
        self.open_loop = open_loop
        self.moving = False

    def state(self, t: float, x: float, y: float, psi: float, u: float, v: float, r: float) -> str | None:
        """Why the state at t means the run diverged, or None."""
        if not all(math.isfinite(q) for q in (x, y, psi, u, v, r)):
            return (f"state is not finite at t={t:.3f} s: x={x:g}, y={y:g}, psi={psi:g}, "
                    f"u={u:g}, v={v:g}, r={r:g}")
        if self.open_loop:
            return None
        if u > U_MOVING:
            self.moving = True
        elif u <= 0.0 and self.moving:
            return f"surge speed u={u:.3g} m/s <= 0 at t={t:.3f} s: LOS guidance (12) needs u > 0"
        return None

    def step(self, t: float, x_e: float, y_e: float, tau_u: float, tau_r: float) -> str | None:
        """Why the controller's path errors or command at t mean the run diverged, or None."""
        if not (math.isfinite(x_e) and math.isfinite(y_e)) and not self.open_loop:
            return f"path error (x_e, y_e) = ({x_e:g}, {y_e:g}) m is not finite at t={t:.3f} s"
        off_path = abs(y_e) > self.bound or abs(x_e) > self.bound
        if off_path and not self.open_loop:
            return f"path error (x_e, y_e) = ({x_e:.1f}, {y_e:.1f}) m past {self.bound:g} m at t={t:.3f} s"
        if not (math.isfinite(tau_u) and math.isfinite(tau_r)):
            return f"command is not finite at t={t:.3f} s: tau=({tau_u}, {tau_r})"
        return None
