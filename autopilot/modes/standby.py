"""Standby: the autopilot commands nothing and arms nothing; it heartbeats MAV_STATE_STANDBY and waits.

One-shot (``asv-autopilot MISSION``), it waits for the vehicle's heartbeat (``--connect-timeout``, then exit 4)
and starts the run at once. A service (``--standby``) waits for the operator: MAV_CMD_MISSION_START from the
ground station, or, on ArduPilot, the boat put in AUTO (QGroundControl's Start Mission, MAVProxy's ``mode
auto``) or, with the GUIDED profile, in GUIDED (autopilot/operator.py). Meanwhile it keeps the vehicle's plan
in view: a vehicle with no mission gets the mission file's path written to it as waypoints
(mission.plan.items_from_path), so that a ground station draws the path the boat would follow, and ArduPilot
takes AUTO (it refuses AUTO without a mission: "No Mission. Can't set AUTO.", measured).
"""

from __future__ import annotations

from typing import Any

from autopilot.exits import EXIT_NO_VEHICLE
from autopilot.modes.base import Mode
from autopilot.plans import file_path_items, holds_file_path
from mission.mavlink.protocol import MISSION, Download, Upload

SAY_S = 10.0  # [s] between "still waiting" lines
ORIGIN_S = 1.0  # [s] between requests for an origin the state still needs
RETRY_S = 5.0  # [s] before the vehicle's plan is checked again (ArduPilot's store answers only once it is up)


class Standby(Mode):
    name = "standby"
    updates_on_input = True  # one-shot: the run starts as soon as the vehicle's heartbeat is in

    def enter(self, why: str, **kw: Any) -> None:
        ap = self.ap
        self.since = ap.clock()
        self.next_say = ap.clock() + SAY_S
        self.shown = False  # the vehicle's plan has been checked (and the path written to it, if it had none)
        self.next_check = -1e300  # when to check it (again, after a vehicle that could not answer yet)
        self.next_origin = -1e300
        if not ap.cfg.standby:
            ap.say("waiting for the vehicle's heartbeat")
        elif why != "started":
            ap.say(f"standby ({why})", operator=True)
        else:
            ap.say("standby: waiting for a start (MISSION_START from the ground station"
                   + (", or the boat put in AUTO" if ap.profile.speaks_ardupilot else "") + ")", operator=True)

    def update(self, now: float, period: float) -> None:
        ap = self.ap
        if not ap.cfg.standby:
            if ap.gate.vehicle_hb is not None:
                ap.operator.start("the vehicle is there", first_item=None)
            elif now - self.since > ap.cfg.connect_timeout_s:
                why = f"no vehicle heartbeat within {ap.cfg.connect_timeout_s:g} s"
                ap.say(why, "WARN")
                ap.finish(EXIT_NO_VEHICLE, why)
            return
        if ap.gate.vehicle_hb is None or now - ap.gate.vehicle_wall > ap.cfg.lost_s:
            if now >= self.next_say:
                self.next_say = now + SAY_S
                quiet = now - max(self.since, ap.gate.vehicle_wall)
                ap.say(f"standby: no vehicle heard for {quiet:.0f} s; waiting for it")
            self.shown = False
            return
        a = ap.gate.assembler
        if a is not None and a.needs() and now >= self.next_origin:  # ArduPilot: the frame's origins, for a state
            self.next_origin = now + ORIGIN_S
            for name in a.needs():
                ap.link.send_request_message(name)
            return
        if self.steps is None and not self.shown and now >= self.next_check:
            self.next_check = now + RETRY_S
            self.steps = self._show_path()
        if self.steps is not None:
            self.step()

    def _show_path(self):
        """Read the vehicle's mission; if it has none (home at most), write the mission file's path to it."""
        ap = self.ap
        if ap.inbound.transfer is not None and not ap.inbound.transfer.done:
            return
        peer = ap.link.vehicle or (1, 1)
        dl = ap.inbound.begin(Download(ap.link, peer, MISSION, ap.clock()))
        while not dl.done:
            yield
        if dl.error is not None:
            ap.say(f"could not read the vehicle's mission ({dl.error}); trying again in {RETRY_S:g} s", "WARN")
            return
        items, _ = file_path_items(ap.mission, ap.gate.frame_origin(ap.mission.origin))
        if len(dl.items) > 1:
            self.shown = True
            if not holds_file_path(dl.items, items):
                ap.say(f"the vehicle holds a plan of {len(dl.items) - 1} items: a start follows it")
            return
        up = ap.inbound.begin(Upload(ap.link, peer, items, ap.clock()))
        while not up.done:
            yield
        if up.error is not None:
            ap.say(f"could not write the mission's path to the vehicle ({up.error}); trying again in {RETRY_S:g} s",
                   "WARN")
        else:
            self.shown = True
            ap.say(f"the mission's path written to the vehicle as {len(items) - 2} waypoints (within 0.1 m), for "
                   "ground stations to draw", operator=True)
