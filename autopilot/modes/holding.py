"""Holding: the boat keeps a point against the water (autopilot/station.py, weathervaning on the observer's d_hat).

Entered, each with the point it holds:

- on a pause, where the mission says so (``[failsafe] pause = "hold"``, the default; "drift" pauses as before:
  autopilot/modes/paused.py), at the boat's position;
- at the path's end in a service (``[failsafe] path_end = "hold"``, the default, as an ArduPilot boat loiters at
  its mission's end), at the boat's position;
- on MAV_CMD_NAV_LOITER_UNLIM from the ground station: at its position (params 5, 6: lat, lon), or here (both 0);
- on ArduPilot, the boat put in LOITER by the operator (the autopilot holds in MANUAL with its own laws);
- at home, at the end of a return (autopilot/modes/returning.py);
- at a plan's loiter (NAV_LOITER_UNLIM: until resumed; NAV_LOITER_TIME, a waypoint's hold time: for its time,
  then the run resumes on its own);
- on the ground station's loss (``[failsafe] gcs_lost = "hold"``, the default) or a breach of the fence
  (``[failsafe] fence = "hold"``).

The run stays open while holding: a resume after a pause (DO_PAUSE_CONTINUE 1, MISSION_START) rejoins the
path near where it paused; a MISSION_START after the path's end starts the next run from where the boat is.
The observer (8)-(10) steps on with the command applied, so d_hat follows the water, and the fence still holds
for a boat that is outside it and more than LEASH_M from its point (a hold the fence's own action began, outside,
is held).
Refused where nothing can hold the boat: no run, no state, a point that is not one or is outside the fence,
and ArduPilot GUIDED, whose speed and yaw-rate loops take no thrust of ours (the pause then drifts, as before).
"""

from __future__ import annotations

import math
from typing import Any

from autopilot import handshake
from autopilot.exits import Stop
from autopilot.modes.base import Mode
from autopilot.station import StationKeeper
from mission.mavlink.wire import from_usec

GAP_S = 1.0  # [s] a longer gap between two states restarts the observer's momentum (keeping d_hat)
LEASH_M = 20.0  # [m] outside the fence, a boat farther than this from its point is not held: the fence's action


class Holding(Mode):
    name = "holding"
    active = True
    answers_states = True  # lockstep: each state answered with the law's command

    def refusal(self, why: str, **kw: Any) -> str | None:
        ap, run, s = self.ap, self.ap.run, self.ap.gate.latest
        if run is None:
            return "nothing is running"
        if ap.profile.vehicle_inner_loops:
            return (f"{ap.profile.name}: the boat's own speed and yaw-rate loops take no thrust from this autopilot "
                    "(put the boat in LOITER for ArduPilot's own)")
        if s is None:
            return "no state from the vehicle"
        point = kw.get("point")
        if point is not None:
            x, y = point
            if not (math.isfinite(x) and math.isfinite(y)):
                return f"the point to hold ({x}, {y}) is not a position"
            dist = math.hypot(x, y)
            if dist > run.safety.max_range_m:
                return (f"the point to hold is {dist:.0f} m from the path frame's origin, outside the fence "
                        f"({run.safety.max_range_m:.0f} m)")
        return None

    def enter(self, why: str, **kw: Any) -> None:
        ap, run, s = self.ap, self.ap.run, self.ap.gate.latest
        assert run is not None and s is not None
        self.why = why
        self.resumable: bool = kw.get("resumable", False)  # a pause: a resume goes back to the path
        if kw.get("then"):  # how the run got here (the path's end): its ended_by begins with it
            run.finished = f"{kw['then']}, then held station"
        self.theta = run.controller.theta  # where it left the path, to rejoin near
        seconds = kw.get("seconds", math.inf)  # a plan's timed hold: then a resume of its own
        self.until = from_usec(s.time_usec) + seconds if math.isfinite(seconds) else math.inf
        x_t, y_t = kw.get("point") or (s.x, s.y)
        v = run.mission.vessel
        self.observer = run.controller.observer  # the run's own (its gains, its discretization), d_hat kept;
        self.observer.reset(s.u, s.v, s.r)  # a resume or the next run starts laws of their own
        self.keeper = StationKeeper(v.m11, v.m22, v.m33, v.d33, v.tau_u_max, v.tau_r_max, x_t, y_t, s.psi,
                                    self.observer.d_hat)
        self.applied = (0.0, 0.0)
        self.last_usec = self.since_usec = s.time_usec  # since: a resume does not count the hold in the duration
        self.ticks = 0
        self.farthest = 0.0  # [m] from the point, since entered
        ap.supervisor.clear_failsafe()
        mode, hb = ap.profile.drive_mode, ap.gate.vehicle_hb
        if mode is not None and hb is not None and hb.custom_mode != mode:  # the operator's LOITER: ours is MANUAL
            self.steps = handshake.set_mode(ap, mode, tries=2)
        where = (f"at {x_t:.1f} m N, {y_t:.1f} m E, {math.hypot(x_t - s.x, y_t - s.y):.1f} m from the boat")
        ap.say(f"paused ({why}): holding station {where}" if self.resumable else f"holding station ({why}): {where}",
               operator=True)

    @property
    def point(self) -> tuple[float, float]:
        return self.keeper.x_t, self.keeper.y_t

    def rejoin_at(self, theta: float) -> None:
        """A jump while holding after a pause (autopilot/operator.py): the resume rejoins the path near theta."""
        self.theta = theta

    def update(self, now: float, period: float) -> None:
        ap, run = self.ap, self.ap.run
        assert run is not None
        try:
            self.step()
        except Stop as exc:  # the boat did not go back to its driving mode: it is held all the same
            ap.say(f"holding: could not put the boat back in its driving mode: {exc}", "WARN")
        s = self.new_state(now)
        if s is None:
            return
        if from_usec(s.time_usec) >= self.until:
            ap.operator.resume(f"{self.why}: done")
            return
        h = from_usec(s.time_usec) - from_usec(self.last_usec)
        if s.time_usec > self.last_usec:
            if h > GAP_S:
                self.observer.reset(s.u, s.v, s.r)
            else:
                self.observer.step(s.u, s.v, s.r, self.applied[0], self.applied[1], h)
            self.last_usec = s.time_usec
        else:
            h = 0.0
        d_hat = self.observer.d_hat
        tau_u, tau_r = self.keeper.step(s.x, s.y, s.psi, s.u, s.v, s.r, d_hat, h)
        if not (math.isfinite(tau_u) and math.isfinite(tau_r)):
            tau_u, tau_r = 0.0, 0.0
        breach = run.safety.fence(s.x, s.y, 0.0)
        if breach is not None and self.keeper.diag.distance > LEASH_M:  # outside, and not held where it was put
            ap.supervisor.fence_breached(f"{breach}, {self.keeper.diag.distance:.0f} m from the point held")
            return
        self.applied = run.output.send(ap.link, s, tau_u, tau_r, 0.0, False)
        run.last_out = (s, tau_u, tau_r, 0.0, False)
        run.last_used_usec = s.time_usec
        self.ticks += 1
        self.farthest = max(self.farthest, self.keeper.diag.distance)
        if run.view is not None:  # the boat watched while it holds; no path: its quantities NaN
            nan = math.nan
            run.view.autopilot_tick((from_usec(s.time_usec), s.x, s.y, s.psi, s.u, s.v, s.r, self.theta, nan, nan,
                                     self.keeper.psi_d, nan, nan, tau_u, tau_r, d_hat[0], d_hat[1], d_hat[2], period,
                                     0.0))

    def exit(self) -> None:
        super().exit()
        if self.ticks:
            self.ap.say(f"held station {self.ticks} ticks, at most {self.farthest:.2f} m from the point")

