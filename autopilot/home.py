"""Home: where a return goes (autopilot/modes/returning.py), as ArduPilot keeps it.

Home is where the boat was when the first run began steering (ArduPilot sets it on arming), or where the
operator's MAV_CMD_DO_SET_HOME put it: param1 1, where the boat is; else params 5, 6 (lat, lon [deg]). A home
that is not a position, or outside the fence ([safety] max_range_m, or the range drawn about the path), is
refused and said. HOME_POSITION answers MAV_CMD_REQUEST_MESSAGE (param1 242), and follows each DO_SET_HOME;
with nothing known of home the request is refused (MAV_RESULT_FAILED), and said.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from autopilot.mavlink_io import CommandIn
from autopilot.trail import Trail
from mission.geodesy import geodetic_to_ned, ned_to_geodetic
from mission.schema import fence_range

if TYPE_CHECKING:
    from autopilot.loop import Autopilot

HOME_POSITION_ID = 242  # the message REQUEST_MESSAGE asks for
ACCEPTED, DENIED, FAILED = 0, 2, 4  # MAV_RESULT


class Home:
    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.point: tuple[float, float] | None = None  # [m] north, east in the path frame
        self.trail = Trail()  # where the boat has been since home, for SmartRTL (started with home)

    def position_of(self, lat: float, lon: float) -> tuple[float, float] | None:
        """lat, lon [deg] as north, east [m] in the path frame; None for what is not a position."""
        if not (math.isfinite(lat) and math.isfinite(lon) and -90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            return None
        lat0, lon0, _ = self.ap.gate.frame_origin(self.ap.mission.origin)
        return geodetic_to_ned(lat, lon, lat0, lon0)

    def here_if_unset(self) -> None:
        """Home where the boat is, if none is known yet (the first run's first command)."""
        s = self.ap.gate.latest
        if self.point is None and s is not None:
            self.point = (s.x, s.y)
            self.trail.start(s.x, s.y)
            self.ap.say(f"home set where the boat is: {s.x:.1f} m N, {s.y:.1f} m E")

    def set_from(self, c: CommandIn) -> int:
        """DO_SET_HOME (the module docstring); returns the MAV_RESULT."""
        ap = self.ap
        if c.params[0] == 1.0:
            s = ap.gate.latest
            if s is None:
                ap.say("home refused: no state from the vehicle to set it at", "WARN", operator=True)
                return FAILED
            point: tuple[float, float] | None = (s.x, s.y)
        else:
            point = self.position_of(*c.lat_lon())
            if point is None:
                ap.say(f"home refused: ({c.params[4]:g}, {c.params[5]:g}) is not a position", "WARN", operator=True)
                return DENIED
        limit = fence_range(ap.run.mission if ap.run is not None else ap.mission)
        dist = math.hypot(*point)
        if dist > limit:
            ap.say(f"home refused: {dist:.0f} m from the path frame's origin, outside the fence ({limit:.0f} m)",
                   "WARN", operator=True)
            return DENIED
        self.point = point
        self.trail.start(*point)  # the way back: along the boat's trail from here on, then straight to this home
        ap.say(f"home set: {point[0]:.1f} m N, {point[1]:.1f} m E", operator=True)
        self.report()
        return ACCEPTED

    def report(self) -> int:
        """HOME_POSITION (REQUEST_MESSAGE, and after a DO_SET_HOME); returns the MAV_RESULT."""
        ap = self.ap
        if self.point is None:
            ap.say("HOME_POSITION: nothing is known of home yet", "WARN", operator=True)
            return FAILED
        lat0, lon0, alt = ap.gate.frame_origin(ap.mission.origin)
        lat, lon = ned_to_geodetic(self.point[0], self.point[1], lat0, lon0)
        ap.link.send_home_position(lat, lon, alt, self.point[0], self.point[1])
        return ACCEPTED
