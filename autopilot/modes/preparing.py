"""Preparing: everything between a start (or a resume) and the first command, one step a tick.

A start: on ArduPilot, a boat the operator put in AUTO is put in HOLD first (ArduPilot's own AUTO would steer
it meanwhile); the telemetry streams, a first state and its rate (autopilot/handshake.py); the run's path (a
service reads the vehicle's mission now: autopilot/plans.py; one-shot follows the mission file), refused where the
profile cannot fly its hull (autopilot/lifecycle.py: GUIDED on a hull that departs from straight too fast); the pre-arm
checks and the EKF's fix; the profile's mode (MANUAL or GUIDED); arming. A resume: the profile's mode again
and, if need be, arming; then the laws start afresh at the path point nearest the boat.

A step that cannot go on ends the run (autopilot.loop.Stop: handed back, with its exit code and reason).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

from autopilot import handshake
from autopilot.exits import EXIT_FAILED, Stop
from autopilot.modes.base import Mode
from autopilot.plans import RunPlan, file_path_items, file_path_plan, file_plan, holds_file_path, plan_from_vehicle
from mission.mavlink.ardupilot import ROVER_LOOP_HZ, rover_mode_name
from mission.mavlink.protocol import FENCE, MISSION, Download, Item
from mission.plan import PlanError

AUTO = 10  # Rover's custom_mode


class Preparing(Mode):
    name = "preparing"
    active = True
    updates_on_input = True

    def enter(self, why: str, **kw: Any) -> None:
        self.why = why
        self.resume = kw.get("resume", False)
        self.steps = self._resume(kw.get("near")) if self.resume else self._start(kw.get("first_item"))

    def update(self, now: float, period: float) -> None:
        ap = self.ap
        try:
            done = self.step()
        except Stop as stop:
            ap.say(stop.message, "WARN", operator=True)
            ap.life.hand_back(stop.code, stop.message)
            return
        if done:
            ap.set_mode("following", self.why)

    def _start(self, first_item: int | None):
        ap = self.ap
        hb, hold = ap.gate.vehicle_hb, ap.profile.hold_mode
        if hold is not None and hb is not None and hb.custom_mode == AUTO:
            yield from handshake.set_mode(ap, hold, tries=2)
        if ap.gate.assembler is not None:  # the state's frame first: a plan's waypoints are placed in it
            yield from handshake.streams(ap)
            if ap.mission.maneuvers:  # for asv-identify from the tlog alone: the pulses the boat's servos got
                hz = min(ap.cfg.rate_hz, ROVER_LOOP_HZ)
                ap.link.send_message_interval("SERVO_OUTPUT_RAW", 1e6 / hz)
                ap.say(f"maneuvers: SERVO_OUTPUT_RAW asked for at {hz:g} Hz, for the tlog")
        plan, items = (yield from self._plan()) if ap.cfg.standby else (file_plan(ap.mission), None)
        plan = self._operators_speed(plan)
        refusal = ap.life.refusal(plan.mission)
        if refusal is not None:  # before arming: the boat stays as the operator left it
            raise Stop(EXIT_FAILED, f"not starting: {refusal}")
        run = ap.life.new_run(plan, items)
        if ap.cfg.standby:
            ap.say(f"run {run.number}: {plan.source}, u_d {plan.mission.u_d:g} m/s"
                   + (f", in {run.folder}" if run.folder is not None else ""), operator=True)
            for note in plan.notes:
                ap.say(f"warning: {note}", "WARN", operator=True)
        if ap.gate.assembler is None:
            yield from handshake.await_state(ap, lambda: f"no state (ODOMETRY) from the vehicle within "
                                                         f"{ap.cfg.connect_timeout_s:g} s; not arming it")
        else:
            yield from handshake.await_ready(ap)
        if first_item is not None:
            theta = plan.theta_of(first_item)
            if theta is not None:
                self._near_enough(plan, first_item, theta)  # before arming: a start there would end at once
                run.start_theta = theta
        mode = ap.profile.drive_mode
        if mode is not None and not (yield from handshake.set_mode(ap, mode)):
            raise Stop(EXIT_FAILED, f"could not switch the vehicle to {rover_mode_name(mode)}")
        yield from handshake.arm(ap, True)

    def _near_enough(self, plan: RunPlan, item: int, theta: float) -> None:
        """Stop (before arming) where the boat is farther from the path point at item than a run may be off its
        path: the fence ([safety] max_cross_track_m) or the divergence bound ([run] max_cross_track_m) would end
        the run at its first tick (MISSION_START param1 57 with the boat at the start armed it, then handed it
        back: "path error past 200 m")."""
        s = self.ap.gate.latest
        if s is None:
            return
        m = plan.mission
        x, y = m.path.path.point(theta)
        off = math.hypot(s.x - x, s.y - y)
        bound = min(m.safety.max_cross_track_m, m.run.max_cross_track_m)
        if off > bound:
            raise Stop(EXIT_FAILED, f"not starting: item {item} is {off:.0f} m from the boat, past the "
                                    f"{bound:g} m a run may be off its path ([safety] and [run] "
                                    "max_cross_track_m): start from an item nearer the boat, or none")

    def _operators_speed(self, plan: RunPlan) -> RunPlan:
        """The plan at the operator's last DO_CHANGE_SPEED (autopilot/operator.py: for this run and the next
        ones), if any; a slower one gets a duration as much longer, so that the path is still finished."""
        u = self.ap.operator.next_speed
        m = plan.mission
        if u is None or u == m.u_d:
            return plan
        run = dataclasses.replace(m.run, duration_s=m.run.duration_s * max(1.0, m.u_d / u))
        self.ap.say(f"u_d {u:g} m/s, the operator's DO_CHANGE_SPEED (the plan's: {m.u_d:g} m/s)", operator=True)
        return dataclasses.replace(plan, mission=dataclasses.replace(m, u_d=u, run=run))

    def _plan(self):
        """The run's path: the vehicle's mission, read now (with its fence), or the mission file's."""

        ap = self.ap
        peer = ap.link.vehicle or (1, 1)
        lists: dict[int, list[Item]] = {}
        for mission_type in (MISSION, FENCE):
            dl = ap.inbound.begin(Download(ap.link, peer, mission_type, ap.clock()))
            while not dl.done:
                yield
            if dl.error is not None:
                if mission_type == MISSION:
                    raise Stop(EXIT_FAILED, f"could not read the vehicle's mission: {dl.error}")
                dl.items = []  # a vehicle without fences (MAV_MISSION_UNSUPPORTED): none
            lists[mission_type] = dl.items
        origin = ap.gate.frame_origin(ap.mission.origin)
        own, _ = file_path_items(ap.mission, origin)
        items = lists[MISSION]
        if len(items) <= 1 or holds_file_path(items, own):
            return file_path_plan(ap.mission, origin), None
        try:
            return plan_from_vehicle(ap.mission, items, lists[FENCE], origin), items
        except PlanError as exc:
            raise Stop(EXIT_FAILED, f"the vehicle's plan cannot be followed: {exc}") from None

    def _resume(self, near: float | None):
        ap = self.ap
        mode = ap.profile.drive_mode
        hb = ap.gate.vehicle_hb
        if mode is not None and (hb is None or hb.custom_mode != mode) and not (
                yield from handshake.set_mode(ap, mode)):
            raise Stop(EXIT_FAILED, f"could not switch the vehicle to {rover_mode_name(mode)}")
        if ap.gate.vehicle_hb is not None and not ap.gate.vehicle_hb.armed:
            yield from handshake.arm(ap, True)
        ap.life.rejoin(near)
