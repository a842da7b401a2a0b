"""Returning: the boat goes home with the paper's laws, in a straight line or back along its trail, then holds
station there.

Started by MAV_CMD_NAV_RETURN_TO_LAUNCH from the ground station and on ArduPilot by the operator's RTL (a straight
line), by the operator's SMART_RTL (back along the boat's trail, autopilot/trail.py, as Rover's SmartRTL; a boat without
one, a straight line, said), and by the failsafes the mission points at it (``[failsafe] fence = "return"``, the
default, ``gcs_lost = "return"``; "smart_return": along the trail). Home (autopilot/home.py) is where the boat was when
the first run began steering, or where the operator's MAV_CMD_DO_SET_HOME put it; HOME_POSITION answers
MAV_CMD_REQUEST_MESSAGE for it.

A return is a run of its own: the run in progress ends ("returning home"), and the next one follows the line
from the boat to home (mission.shapes.LinePath; along the trail, a C2 spline through its points,
mission.shapes.SplinePath; the same LOS (12)-(13), observer (8)-(10), heading (20)-(28) and
surge (36)-(40) laws, at the mission's u_d); at the line's end the boat holds station at home
(autopilot/modes/holding.py). Its fence is the mission's, widened to the boat's distance where a breach is what
sent it home. Refused, and said: with nothing known of home, a home outside the fence, or with nothing running
(a home nearer than MIN_RETURN_M is reached along a line that long).

Turning for home first. A boat under way and facing away from home is braked and turned before the line's laws start:
the surge thrust brakes it (a time constant BRAKE_S), the heading is held (autopilot.heading.hold_heading) and, once
slower than SLOW_MPS, turned to the way home's first bearing; the way then starts from where the boat is, the laws
afresh. Measured in process on the paper's hull (its 150 N m of yaw moment on m33 = 2.76 kg m^2, and almost no sway
damping): started on the line at 0.5-2 m/s and 0.8 rad or more off its bearing, the laws spun the boat until u < 0
within 0.3 s (LOS (12) needs u > 0: diverged, 13 of 18 starts); from rest they start at any heading, and braked and
turned first, 40 starts of 40 (0 to 2 m/s, 0.5 to 3 rad off) followed their line, turning in 1 to 8 s, on the paper's
hull and the blueboat, in still water and in a 0.3 m/s current. On the SITL pair, a return from a drifting pause
(Rover's HOLD) 1.8 rad off its bearing diverged so before this turn.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from autopilot import handshake
from autopilot.angles import wrap
from autopilot.exits import EXIT_OK, Stop
from autopilot.heading import hold_heading
from autopilot.modes.following import Following
from autopilot.plans import RunPlan
from autopilot.safety import Safety
from mission.mavlink.wire import from_usec
from mission.schema import Mission, PathSpec, Start, fence_range
from mission.shapes import LinePath, SplinePath

MIN_RETURN_M = 1.0  # [m] the shortest line home
TURN_RAD = 0.4  # [rad] a boat more than this off home's bearing is braked and turned before its line starts
SLOW_MPS = 0.5  # [m/s] the surge speed below which it turns
BRAKE_S = 2.0  # [s] the braking surge's time constant
TURN_OMEGA = 1.0  # [rad/s] the turn's critically damped heading loop
TURN_MAX_S = 30.0  # [s] the longest the turn goes on before the line starts all the same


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
        ap.life.close_run(EXIT_OK, f"{why}: returning home")
        self.along_trail: bool = kw.get("along_trail", False)
        if self.along_trail and ap.home.trail.way_home(s.x, s.y) is None:
            ap.say(f"no trail to go back along ({ap.home.trail.lost or 'none kept'}): a straight line home", "WARN",
                   operator=True)
            self.along_trail = False
        way = self._way_home(old.mission, s)
        ap.life.new_run(RunPlan(way, f"the return home ({dist:.0f} m)", (way.path.theta_max,), (0,)))
        ap.supervisor.clear_failsafe()  # (Following.enter's, without its words: said below)
        ap.operator.baseline()
        along = (f", back along its trail ({way.path.theta_max:.0f} m)" if isinstance(way.path.path, SplinePath)
                 else "")
        ap.say(f"returning home ({why}): {dist:.1f} m to {hx:.1f} m N, {hy:.1f} m E{along}", operator=True)
        bearing = self._bearing(way)
        self.turning = dist > MIN_RETURN_M and abs(wrap(s.psi - bearing)) > TURN_RAD
        self.turn_since, self.psi0 = from_usec(s.time_usec), s.psi
        if self.turning:
            ap.say(f"turning for home first: {abs(wrap(s.psi - bearing)):.1f} rad off its bearing at "
                   f"u = {s.u:.1f} m/s")
        mode, hb = ap.profile.drive_mode, ap.gate.vehicle_hb
        if mode is not None and hb is not None and hb.custom_mode != mode:  # from HOLD or the operator's RTL
            self.steps = handshake.set_mode(ap, mode, tries=2)

    @staticmethod
    def _bearing(way: Mission) -> float:
        """The way home's first bearing [rad]: its tangent where it starts."""
        _, _, dx, dy, _, _ = way.path.path.eval(0.0)
        return math.atan2(dy, dx)

    def _way_home(self, m: Mission, s: Any) -> Mission:
        """The return's mission, at the mission's u_d: the line from the boat (state s) to home, or back along the
        trail (a spline through its points, where it has three or more)."""
        hx, hy = self.ap.home.point  # type: ignore[misc]
        points = self.ap.home.trail.way_home(s.x, s.y) if self.along_trail else None
        if points is not None and len(points) >= 3:
            path: LinePath | SplinePath = SplinePath(points)
            length = path.theta_range[1]  # type: ignore[index]
        else:
            length = max(math.hypot(hx - s.x, hy - s.y), MIN_RETURN_M)
            path = LinePath(s.x, s.y, math.atan2(hy - s.y, hx - s.x), length)
        safety = dataclasses.replace(m.safety, max_range_m=max(fence_range(m), math.hypot(s.x, s.y)
                                                               + m.safety.max_cross_track_m))
        run_cfg = dataclasses.replace(m.run, duration_s=max(60.0, math.ceil(3.0 * length / m.u_d / 10.0) * 10.0))
        name = m.name if m.name.endswith("-return") else f"{m.name}-return"
        return dataclasses.replace(
            m, name=name, path=PathSpec(path, 0.0, 0.0, length), run=run_cfg, safety=safety,
            start=Start(x=s.x, y=s.y, psi=s.psi, u=max(s.u, 0.0)), maneuvers=(), stops=())

    def update(self, now: float, period: float) -> None:
        try:
            self.step()
        except Stop as stop:  # the boat stayed in the operator's mode: ArduPilot's own RTL or HOLD has it
            self.ap.say(f"returning: {stop.message}", "WARN")
        if self.turning:
            self._turn(now)
            return
        super().update(now, period)

    def _turn(self, now: float) -> None:
        """Brake, then turn to home's bearing (the module docstring); then the line from here, the laws afresh."""
        ap, run = self.ap, self.ap.run
        assert run is not None and ap.home.point is not None
        s = self.new_state(now)
        if s is None:
            return
        way = self._way_home(run.mission, s)
        bearing = self._bearing(way)
        slow = abs(s.u) < SLOW_MPS
        waited = from_usec(s.time_usec) - self.turn_since
        if (slow and abs(wrap(s.psi - bearing)) < TURN_RAD) or waited > TURN_MAX_S:
            self.turning = False
            run.plan = dataclasses.replace(run.plan, mission=way, thetas=(way.path.theta_max,))
            run.safety = Safety(way, ap.life.duration(way))
            ap.say(f"turned for home in {waited:.1f} s: on its way home, {way.path.theta_max:.1f} m")
            ap.life.rejoin(None)
            return
        breach = run.safety.fence(s.x, s.y, 0.0)
        if breach is not None:
            ap.supervisor.fence_breached(breach)
            return
        v = run.mission.vessel
        tau_r = hold_heading(s.psi, s.r, s.u, s.v, bearing if slow else self.psi0, v.m11, v.m22, v.m33, v.d33, 0.0,
                             v.tau_r_max, TURN_OMEGA)
        tau_u = max(-v.tau_u_max, min(v.tau_u_max, -(v.m11 / BRAKE_S - v.d11) * s.u))
        run.output.send(ap.link, s, tau_u, tau_r, 0.0, False)
        run.last_out = (s, tau_u, tau_r, 0.0, False)
        run.last_used_usec = s.time_usec

    def path_end(self, reason: str) -> bool:
        """Home: holding station there."""
        return self.ap.set_mode("holding", "home reached", point=self.ap.home.point, then=reason)
