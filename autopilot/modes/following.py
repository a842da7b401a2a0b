"""Following: the paper's laws steer the boat along the run's path, once a tick.

Each tick on a fresh state (lockstep: each new state; real time: the newest, if it is younger than
``--stale-timeout``): the run's end (theta_max, or its duration, counted from its first command), the
supervisor's checks of the state and of the step (divergence, the fence, the speed limit), the controller's
step on the state carried to when the command acts (its age: TIMESYNC), the command through the profile's
output stage, and what the operator watches: NAV_CONTROLLER_OUTPUT and MISSION_CURRENT (4 Hz), and
MISSION_ITEM_REACHED as the virtual target passes each of the path's waypoints, and the plan's stops there: a
loiter or a waypoint's hold time holds station at its point (autopilot/modes/holding.py) for its time, then
resumes; NAV_RETURN_TO_LAUNCH returns home. With no fresh state the
supervisor commands zero (the stale-state failsafe) until states return, or hands back once the vehicle is
lost.

The first tick places the boat on the path: at the mission's start if it is within RESUME_M of [start], else
at the path point nearest it (an autopilot restarted mid-run, a real boat that is where it is); a start from an
item (MISSION_START's first item) starts there.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from autopilot.clock import MAX_AGE_S
from autopilot.exits import EXIT_FENCE, EXIT_OK, Stop
from autopilot.mavlink_io import StateIn
from autopilot.modes.base import Mode
from autopilot.plans import RunStop
from autopilot.safety import Safety
from mission.mavlink.wire import from_usec
from mission.paths import PathError

RESUME_M = 5.0  # [m] a first state farther than this from the mission's [start] starts at the nearest path point
NAV_REPORT_S = 0.25  # [s] vehicle time between navigation reports (NAV_CONTROLLER_OUTPUT, MISSION_CURRENT)


class Following(Mode):
    name = "following"
    active = True
    answers_states = True

    def enter(self, why: str, **kw: Any) -> None:
        ap = self.ap
        ap.supervisor.clear_failsafe()
        ap.operator.baseline()
        if ap.cfg.standby:
            ap.say(why, operator=True)

    def update(self, now: float, period: float) -> None:
        ap, run = self.ap, self.ap.run
        assert run is not None
        s = ap.gate.latest
        if ap.cfg.lockstep:
            fresh = s is not None and s.time_usec > run.last_used_usec
        else:
            fresh = s is not None and now - ap.gate.latest_wall <= ap.cfg.stale_s
        if not fresh:
            ap.supervisor.stale(now)
            return
        assert s is not None
        ap.supervisor.fresh()
        reason = self._end(s)
        if reason is not None:
            ap.say(f"finished: {reason}", operator=True)
            if not (reason.startswith("end of path") and self.path_end(reason)):
                ap.life.hand_back(EXIT_OK, reason)
            return
        try:
            self._steer(s, now, period)
        except Stop as stop:
            if stop.code == EXIT_FENCE:
                ap.supervisor.fence_breached(stop.message)  # the mission's [failsafe] fence action
                return
            ap.say(stop.message, "WARN", operator=True)
            ap.life.hand_back(stop.code, stop.message)

    def path_end(self, reason: str) -> bool:
        """The path ended (reason): True where a mode took the boat over: a plan's return at its last waypoint,
        else the mission's [failsafe] path_end."""
        run = self.ap.run
        assert run is not None
        for stop in run.plan.stops:
            if stop.kind == "return" and stop not in run.stops_done:
                return self._make(stop)
        return self.ap.supervisor.path_end(reason)

    def _make(self, stop: RunStop) -> bool:
        """A plan's stop, once: hold station at its point for its time (then resume), or return home."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        run.stops_done.add(stop)
        if stop.kind == "return":
            return ap.set_mode("returning", f"item {stop.seq}: NAV_RETURN_TO_LAUNCH")
        held = "until resumed" if math.isinf(stop.seconds) else f"for {stop.seconds:g} s"
        return ap.set_mode("holding", f"item {stop.seq}: holding {held}", point=stop.point, resumable=True,
                           seconds=stop.seconds)

    def _end(self, s: StateIn) -> str | None:
        """The duration counts from the run's first command, not from the vehicle's boot (an ArduPilot boat's
        clock starts at power-up), and not the time paused or holding before a resume (a plan's loiter)."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        d = ap.life.duration(run.mission)
        t = from_usec(s.time_usec)
        t0 = run.t0 if run.t0 is not None else t
        if t - t0 - run.stopped_s >= d - 1e-9:
            since = f", {t - t0:.2f} s after the first command" if t0 > 0.0 else ""
            if run.stopped_s > 0.0:
                since += f", {run.stopped_s:.2f} s of it stopped"
            return f"duration reached (t = {t:.2f} s{since})"
        theta_max = run.mission.path.theta_max
        if theta_max is not None and run.controller.theta >= theta_max:
            return f"end of path (theta = {run.controller.theta:.2f})"
        return None

    def _steer(self, s: StateIn, now: float, period: float) -> None:
        """Run the controller on s and send the command stamped with s.time_usec."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        t_start = ap.clock()
        ctrl = run.controller
        t = from_usec(s.time_usec)
        if run.t0 is None:
            run.t0 = t
            self._place(s)
        if not ap.cfg.lockstep and s.time_usec == run.last_used_usec:
            run.held_ticks += 1  # no new state since the last tick: the controller holds its command
        age = ap.state_age.age(s, t, now, ap.gate.latest_wall if s is ap.gate.latest else now)
        if age > MAX_AGE_S:  # it waited too long to be carried forward: hold the last command, do not steer on it
            run.late_states += 1
            if run.late_states == 1:
                ap.say(f"state held: {age:.2f} s old when read (the loop was stalled?); steering waits for a "
                       "newer one", "WARN")
            return
        ap.supervisor.check_state(t, s)
        tau_u, tau_r = ap.supervisor.check_step(t, s, age)
        dg = ctrl.diag
        over = ap.supervisor.speed(s.u)
        ap.life.mark_steering()
        if self.name == "following":  # the way a SmartRTL goes back (a return adds nothing to it)
            ap.home.trail.add(s.x, s.y)
        applied = run.output.send(ap.link, s, tau_u, tau_r, dg.beta1, over)
        run.last_out = (s, tau_u, tau_r, dg.beta1, over)
        if t >= run.next_nav_report:
            run.next_nav_report = t + NAV_REPORT_S
            self._report(s, dg.theta, dg.psi_d, dg.psi_F, dg.y_e)
        self._waypoints(dg.theta)
        ctrl.set_applied(*applied)
        compute = ap.clock() - t_start
        run.last_used_usec = s.time_usec
        run.ticks += 1
        if run.view is not None:
            run.view.autopilot_tick((
                t, s.x, s.y, s.psi, s.u, s.v, s.r, dg.theta, dg.x_e, dg.y_e, dg.psi_d, dg.psi_F, dg.beta1, tau_u,
                tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r, period, compute,
            ))
        if run.record is not None:
            # time_usec: the state's stamp (it joins the vehicle's truth); t: the laws' time, when the command acts
            # (autopilot/predictor.py), the stamp plus the age column
            run.record.write((
                s.time_usec, dg.t, now, s.x, s.y, s.psi, s.u, s.v, s.r, dg.theta, dg.x_e, dg.y_e, dg.psi_d,
                dg.psi_F, dg.alpha, dg.beta1, tau_u, tau_r, dg.d_hat_u, dg.d_hat_v, dg.d_hat_r, period, compute,
                0, dg.age,
            ))
        ap.supervisor.limit_cycle(t)

    def _place(self, s: StateIn) -> None:
        """Where on the path the run starts (the module docstring); the fence's default range is drawn about
        that part of the path: restarting from the mission's start would put the boat tens of metres off the
        path and trip the fence on the first tick."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        m = run.mission
        if run.start_theta is not None:
            run.placed(run.start_theta)
            ap.say(f"starting at theta = {run.start_theta:.2f} (MISSION_START's first item)")
            return
        off = math.hypot(s.x - m.start.x, s.y - m.start.y)
        if off <= RESUME_M:
            run.placed(run.controller.theta)
            return
        try:
            theta = m.path.path.closest_theta(s.x, s.y, *m.theta_search_range())
            px, py = m.path.path.point(theta)
        except PathError as exc:
            ap.say(f"warning: the boat is {off:.1f} m from the mission's start, and no nearer path point was "
                   f"found ({exc}); starting from the mission's start", "WARN")
            return
        run.placed(theta)
        moved = dataclasses.replace(m, path=dataclasses.replace(m.path, theta0=theta),
                                    start=dataclasses.replace(m.start, x=s.x, y=s.y, psi=s.psi))
        run.safety = Safety(moved, ap.life.duration(m))
        ap.say(f"the boat is {off:.1f} m from the mission's start: resuming at the path point nearest it "
               f"(theta = {theta:.2f}, {math.hypot(px - s.x, py - s.y):.1f} m away)")

    def _report(self, s: StateIn, theta: float, psi_d: float, psi_F: float, y_e: float) -> None:
        """NAV_CONTROLLER_OUTPUT as Rover fills it (bearings, the distance to the path's end, xtrack, the speed
        error) and MISSION_CURRENT (the item ahead, of the items after home)."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        m = run.mission
        end = m.path.theta_max
        dist = 0.0
        if end is not None:
            ex, ey = m.path.path.point(end)
            dist = math.hypot(ex - s.x, ey - s.y)
        plan = run.plan
        total = plan.seqs[-1] if plan.seqs else 0
        ap.link.send_nav_report(psi_d, psi_F, dist, y_e, run.controller.u_d - s.u, plan.seq_at(theta), total)

    def _waypoints(self, theta: float) -> None:
        """MISSION_ITEM_REACHED for each of the plan's waypoints the virtual target has passed; on ArduPilot the
        boat's current item follows (DO_SET_MISSION_CURRENT), so its own MISSION_CURRENT shows the progress."""
        ap, run = self.ap, self.ap.run
        assert run is not None
        thetas = run.plan.thetas
        k = run.reached
        while k + 1 < len(thetas) and thetas[k + 1] <= theta:
            k += 1
            seq = run.plan.seqs[k]
            ap.link.send_mission_item_reached(seq)
            if k + 1 < len(thetas) and ap.profile.speaks_ardupilot and ap.cfg.standby:
                ap.operator.boat_current(run.plan.seqs[k + 1])
        run.reached = k
        for stop in run.plan.stops:  # a loiter, a hold time, a return: once each, as the target passes it
            if stop.theta <= theta + 1e-9 and stop not in run.stops_done:
                self._make(stop)
                return
