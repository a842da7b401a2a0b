"""What the autopilot enforces on any vehicle: a geofence and a speed limit (mission [safety]).

- Fence: the boat is more than ``max_cross_track_m`` from the path (the LOS
  cross-track error y_e, eq. (4)), or farther than ``max_range_m`` from the
  NED origin. Either ends the run: stop and hand back (HOLD on ArduPilot,
  zero thrust and disarm on SITL).
- Speed limit: above ``max_speed_mps`` of surge speed u, forward thrust is
  withheld (tau_u <= 0; GUIDED: a zero speed target) until the boat is
  below 95% of it again. The run goes on. It is the surge speed, not the
  speed over ground, because the paper's hull sideslips hard in tight
  turns: measured under asv-sim at u_d = 2 m/s, the speed over ground
  peaks at 4.2 m/s on the paper's path and 6.1 m/s on the lemniscate while
  u stays near 2 m/s; a limit over ground would cut thrust in every turn.

Pure: the loop asks and acts; no I/O here.
"""

from __future__ import annotations

import math

from mission.schema import Mission, default_range


class Safety:
    def __init__(self, mission: Mission, duration_s: float | None = None) -> None:
        """duration_s: the run's (--duration), which draws the default fence; default [run] duration_s."""
        s = mission.safety
        self.max_cross_track_m = s.max_cross_track_m
        self.max_range_m = s.max_range_m if s.max_range_m is not None else default_range(mission, duration_s)
        self.max_speed_mps = mission.max_speed()
        self.overspeed = False

    def fence(self, x: float, y: float, y_e: float) -> str | None:
        """Why the boat is outside the fence, or None [m]."""
        if abs(y_e) > self.max_cross_track_m:
            return f"fence: {abs(y_e):.1f} m from the path (limit {self.max_cross_track_m:g} m)"
        dist = math.hypot(x, y)
        if dist > self.max_range_m:
            return f"fence: {dist:.1f} m from the origin (limit {self.max_range_m:.0f} m)"
        return None

    def speed(self, u: float) -> bool:
        """True while the surge speed u [m/s] is above the limit (hysteresis: back below 95% of it)."""
        if self.overspeed:
            self.overspeed = u > 0.95 * self.max_speed_mps
        else:
            self.overspeed = u > self.max_speed_mps
        return self.overspeed
