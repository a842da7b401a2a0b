"""Returning: the boat goes home along a straight line with the paper's laws, then holds station there.

Started by MAV_CMD_NAV_RETURN_TO_LAUNCH from the ground station, on ArduPilot by the operator's RTL or SmartRTL,
and by the failsafes the mission points at it (``[failsafe] fence = "return"``, the default, and
``gcs_lost = "return"``). Home (autopilot/home.py) is where the boat was when the first run began steering,
or where the operator's MAV_CMD_DO_SET_HOME put it; HOME_POSITION answers MAV_CMD_REQUEST_MESSAGE for it.

A return is a run of its own: the run in progress ends ("returning home"), and the next one follows the line
from the boat to home (mission.shapes.LinePath, the same LOS (12)-(13), observer (8)-(10), heading (20)-(28) and
surge (36)-(40) laws, at the mission's u_d); at the line's end the boat holds station at home
(autopilot/modes/holding.py). Its fence is the mission's, widened to the boat's distance where a breach is what
sent it home. Refused, and said: with nothing known of home, a home outside the fence, or with nothing running
(a home nearer than MIN_RETURN_M is reached along a line that long).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from autopilot import handshake
from autopilot.exits import EXIT_OK, Stop
from autopilot.modes.following import Following
from autopilot.plans import RunPlan
from mission.schema import PathSpec, Start, fence_range
from mission.shapes import LinePath

MIN_RETURN_M = 1.0  # [m] the shortest line home


class Returning(Following):
    name = "returning"

    def refusal(self, why: str, **kw: Any) -> str | None:
        ap, s = self.ap, self.ap.gate.latest
        if ap.run is None:
            return "nothing is running: a return steers a boat that is under way or holding"
        if s is None:
            return "no state from the vehicle"
        home = ap.home.point
        if home is None:
            return "nothing is known of home yet (it is set when the first run starts steering, or by DO_SET_HOME)"
        limit = fence_range(ap.mission)
        dist = math.hypot(*home)
        if dist > limit:
            return f"home is {dist:.0f} m from the path frame's origin, outside the fence ({limit:.0f} m)"
        if ap.profile.vehicle_inner_loops:
            return f"{ap.profile.name}: put the boat in RTL for ArduPilot's own return"
        return None

    def enter(self, why: str, **kw: Any) -> None:
        ap, s, old = self.ap, self.ap.gate.latest, self.ap.run
        assert s is not None and old is not None and ap.home.point is not None
        hx, hy = ap.home.point
        dist = math.hypot(hx - s.x, hy - s.y)
        m = old.mission
        ap.life.close_run(EXIT_OK, f"{why}: returning home")
        u_d = m.u_d
        length = max(dist, MIN_RETURN_M)
        heading = math.atan2(hy - s.y, hx - s.x)
        path = LinePath(s.x, s.y, heading, length)
        safety = dataclasses.replace(m.safety, max_range_m=max(fence_range(m), math.hypot(s.x, s.y)
                                                               + m.safety.max_cross_track_m))
        run_cfg = dataclasses.replace(m.run, duration_s=max(60.0, math.ceil(3.0 * length / u_d / 10.0) * 10.0))
        home_mission = dataclasses.replace(
            m, name=f"{m.name}-return", path=PathSpec(path, 0.0, 0.0, length), u_d=u_d, run=run_cfg, safety=safety,
            start=Start(x=s.x, y=s.y, psi=s.psi, u=max(s.u, 0.0)), maneuvers=())
        plan = RunPlan(home_mission, f"the return home ({dist:.0f} m)", (length,), (0,))
        ap.life.new_run(plan)
        ap.supervisor.clear_failsafe()  # (Following.enter's, without its words: said below)
        ap.operator.baseline()
        ap.say(f"returning home ({why}): {dist:.1f} m to {hx:.1f} m N, {hy:.1f} m E", operator=True)
        mode, hb = ap.profile.drive_mode, ap.gate.vehicle_hb
        if mode is not None and hb is not None and hb.custom_mode != mode:  # from HOLD or the operator's RTL
            self.steps = handshake.set_mode(ap, mode, tries=2)

    def update(self, now: float, period: float) -> None:
        try:
            self.step()
        except Stop as stop:  # the boat stayed in the operator's mode: ArduPilot's own RTL or HOLD has it
            self.ap.say(f"returning: {stop.message}", "WARN")
        super().update(now, period)

    def path_end(self, reason: str) -> bool:
        """Home: holding station there."""
        return self.ap.set_mode("holding", "home reached", point=self.ap.home.point, then=reason)
