"""What the vehicle sends ground stations unasked: heartbeats and the message streams, per link.

Each link has its own intervals (MAV_CMD_SET_MESSAGE_INTERVAL changes them, in vehicle time, as ArduPilot reads
them; they are scheduled in wall time) and due times. Streams of one interval go out together, in message-id
order, as ArduPilot's buckets do. The personality's hooks (which streams a link gets before anyone asks, which
rates it refuses, when a changed stream goes out next, what a named message holds) stay on the vehicle:
:class:`sitl.runner.Vehicle` and :class:`sitl.rover.RoverVehicle`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from mission.geodesy import ned_to_geodetic
from mission.mavlink.wire import to_usec
from sitl.mavlink_io import MSG_ID, VehicleLink
from sitl.sensors import Measurement
from sitl.vessel import VesselState

if TYPE_CHECKING:
    from sitl.runner import Vehicle

GCS_DEFAULT_INTERVALS = {"GLOBAL_POSITION_INT": 0.1, "ATTITUDE": 0.1, "LOCAL_POSITION_NED": 0.1, "SYS_STATUS": 1.0,
                         "GPS_RAW_INT": 0.2, "VFR_HUD": 0.2, "NAV_CONTROLLER_OUTPUT": 0.2}
HEARTBEAT_S = 1.0


@dataclass
class LinkStreams:
    """One link's message intervals [s], kept in message-id order, and next due times (wall clock)."""

    interval: dict[str, float]
    due: dict[str, float] = field(default_factory=dict)


class Streams:
    """Every link's streams and the heartbeats; ``next_due`` is the earliest wall time one of them is due."""

    def __init__(self, vehicle: Vehicle) -> None:
        self.vehicle = vehicle
        self.per_link = {id(link): LinkStreams(dict(sorted(vehicle._default_intervals(link).items(), key=by_msg_id)))
                         for link in vehicle.links}
        self.next_heartbeat = -math.inf
        self.next_due = -math.inf

    def of(self, link: VehicleLink) -> LinkStreams:
        return self.per_link[id(link)]

    def heartbeats(self, now: float) -> None:
        """A heartbeat on every link, once a second."""
        if now >= self.next_heartbeat:
            for link in self.vehicle.links:
                self.vehicle._send_heartbeat(link)
            self.next_heartbeat = now + HEARTBEAT_S

    def send_due(self, now: float, slack: float = 0.0) -> float:
        """Send every stream due by now + slack; returns the earliest next due time."""
        nxt = math.inf
        for link in self.vehicle.links:
            st = self.of(link)
            for name, interval in st.interval.items():  # in message-id order
                due = st.due.get(name, now)
                if now + slack >= due:
                    self.vehicle._send_named(link, name)
                    due = max(due + interval, now)
                    st.due[name] = due
                nxt = min(nxt, due)
        return nxt

    def set_interval(self, link: VehicleLink, msg_id: float, interval_us: float, now: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL on this link: < 0 off, 0 the default, else that interval [us of vehicle
        time], no faster than the vehicle's min_interval_s. False: refused (an unknown message, the heartbeat, a
        rate the personality refuses)."""
        v = self.vehicle
        name = name_of(msg_id)
        streams = self.of(link)
        if name is None or name == "HEARTBEAT" or not math.isfinite(interval_us) or v._too_fast(msg_id, interval_us):
            return False
        if interval_us < 0:
            streams.interval.pop(name, None)
        elif interval_us == 0:
            default = v._default_intervals(link).get(name)
            if default is None:
                streams.interval.pop(name, None)
            else:
                streams.interval[name] = default
        else:
            # the interval is in vehicle time (as ArduPilot reads it); streams are scheduled in wall time
            streams.interval[name] = max(interval_us * 1e-6 / v.cfg.speedup, v.min_interval_s)
        # ArduPilot keeps streams of one interval in one bucket, sent together: a stream joins the bucket of
        # another at its interval (ArduRover 4.6.2, measured: ATTITUDE then LOCAL_POSITION_NED, one stamp)
        mates = [n for n, i in streams.interval.items() if n != name and i == streams.interval.get(name)]
        streams.due[name] = streams.due.get(mates[0], now) if mates else v._new_interval_due(streams, name, now)
        streams.interval = dict(sorted(streams.interval.items(), key=by_msg_id))  # a bucket goes out in id order
        self.next_due = now  # the loops look at the new interval at once
        return True


def send_message(v: Vehicle, link: VehicleLink, name: str) -> None:
    """One named message of the vehicle's; the state in it is what the vessel reports ([sensors]: the last
    measurement, stamped with its sample time), the true state with ideal sensors."""
    s: VesselState | Measurement = v.sim.state
    ms = round(v.k * v.dt * 1000) & 0xFFFFFFFF
    if not v.sensors.ideal and v.measured is not None:
        s = v.measured
        ms = round(v.measured.t * 1000) & 0xFFFFFFFF
    c, sn = math.cos(s.psi), math.sin(s.psi)
    vn, ve = s.u * c - s.v * sn, s.u * sn + s.v * c
    o = v.mission.origin
    if name == "GLOBAL_POSITION_INT":
        lat, lon = ned_to_geodetic(s.x, s.y, o.lat, o.lon)
        link.send_global_position(ms, lat, lon, o.alt, vn, ve, s.psi)
    elif name == "ATTITUDE":
        link.send_attitude(ms, s.psi, s.r)
    elif name == "LOCAL_POSITION_NED":
        link.send_local_position(ms, s.x, s.y, vn, ve)
    elif name == "SYS_STATUS":
        link.send_sys_status(v.reports_prearm)
    elif name == "EKF_STATUS_REPORT":
        link.send_ekf_status(v.ekf_flags())
    elif name == "ODOMETRY":
        usec = to_usec(s.t) if isinstance(s, Measurement) else v.time_usec
        link.send_odometry(usec, s.x, s.y, s.psi, s.u, s.v, s.r)
    elif name == "HEARTBEAT":
        v._send_heartbeat(link)
    elif name == "GPS_RAW_INT":
        lat, lon = ned_to_geodetic(s.x, s.y, o.lat, o.lon)
        link.send_gps_raw(v.time_usec, lat, lon, o.alt, math.hypot(vn, ve), math.atan2(ve, vn))
    elif name == "VFR_HUD":
        tau_u = v._applied(v.clock())[0]
        link.send_vfr_hud(math.hypot(vn, ve), s.psi, 100.0 * tau_u / v.mission.vessel.tau_u_max)
    elif name in ("NAV_CONTROLLER_OUTPUT", "MISSION_CURRENT"):
        if v.nav is not None:
            link.send_nav_report(v.nav)
    elif name in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
        link.send_origin("ekf" if name == "GPS_GLOBAL_ORIGIN" else "home", o.lat, o.lon, o.alt)


def by_msg_id(item: tuple[str, float]) -> int:
    return MSG_ID.get(item[0], 1 << 24)


def name_of(msg_id: float) -> str | None:
    """The message's name for a MAVLink message id (a command's float parameter); None if it is none of ours."""
    if not math.isfinite(msg_id):
        return None
    for name, mid in MSG_ID.items():
        if mid == int(msg_id):
            return name
    return None
