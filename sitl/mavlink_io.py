"""The vehicle's MAVLink endpoints: the only module on the vehicle side that imports pymavlink.

One :class:`VehicleLink` per connection (to the autopilot; to a ground
station). It turns datagrams into plain inbound records (:class:`ControlsIn`,
:class:`CommandIn`, :class:`HeartbeatIn`; for the ardupilot-rover
personality :class:`RcOverrideIn`, :class:`ManualControlIn`,
:class:`VelocityTargetIn`, :class:`SetModeIn`) and the vehicle's state into
outbound messages, and writes every packet both ways to a .tlog when given
one. Malformed, truncated or non-finite input is counted and dropped, never
raised: a stray datagram must not stop the boat.

The MAVLink plumbing (MAVLink 2, per-datagram parsing, tlog) is
:class:`mission.mavlink.endpoint.Endpoint`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink2

from mission.mavlink.endpoint import Endpoint
from mission.mavlink.logs import TlogWriter
from mission.mavlink.protocol import Item
from mission.mavlink.wire import (
    CONTROL_SURGE,
    CONTROL_YAW,
    FLAG_LOCKSTEP,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
    yaw_to_quaternion,
)

NAN = float("nan")
_UNKNOWN_COVARIANCE = [NAN] + [0.0] * 20  # ODOMETRY: NaN first element = unknown
# pymavlink's numbers this side uses, named here so that nothing else of the side imports pymavlink (the
# other side names its own: the two share no code but mission/)
MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
MAV_RESULT_DENIED = mavlink2.MAV_RESULT_DENIED
MAV_RESULT_UNSUPPORTED = mavlink2.MAV_RESULT_UNSUPPORTED
MAV_CMD_COMPONENT_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
MSG_ID = {
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "SYS_STATUS": mavlink2.MAVLINK_MSG_ID_SYS_STATUS,
    "ODOMETRY": mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    "HEARTBEAT": mavlink2.MAVLINK_MSG_ID_HEARTBEAT,
    "GPS_GLOBAL_ORIGIN": mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    "HOME_POSITION": mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
    "GPS_RAW_INT": mavlink2.MAVLINK_MSG_ID_GPS_RAW_INT,
    "VFR_HUD": mavlink2.MAVLINK_MSG_ID_VFR_HUD,
    "NAV_CONTROLLER_OUTPUT": mavlink2.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT,
    "MISSION_CURRENT": mavlink2.MAVLINK_MSG_ID_MISSION_CURRENT,
    "EKF_STATUS_REPORT": ardupilotmega.MAVLINK_MSG_ID_EKF_STATUS_REPORT,  # the endpoint speaks that dialect
}
# EKF_STATUS_REPORT flags (ardupilotmega EKF_STATUS_FLAGS) as ArduPilot Rover reports them (measured, 4.6.2 SITL)
EKF_FLAGS_FIX = 0x33F  # attitude, velocity, relative and absolute horizontal position, predicted too
EKF_FLAGS_NO_GPS = 0xA7  # attitude, velocity, vertical position, constant-position mode: no GPS used yet
# SYS_STATUS: what this boat has (all healthy); the geofence bit is healthy and not present, so a ground
# station sees no breach (the fence is the autopilot's, [safety])
SENSORS_PRESENT = (mavlink2.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink2.MAV_SYS_STATUS_SENSOR_3D_ACCEL
                   | mavlink2.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink2.MAV_SYS_STATUS_SENSOR_GPS
                   | mavlink2.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink2.MAV_SYS_STATUS_AHRS)
SENSORS_HEALTHY = SENSORS_PRESENT | mavlink2.MAV_SYS_STATUS_GEOFENCE
PARAM_TYPE_REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
MAV_CMD_DO_SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
MAV_CMD_REQUEST_MESSAGE = mavlink2.MAV_CMD_REQUEST_MESSAGE
MAV_RESULT_FAILED = mavlink2.MAV_RESULT_FAILED
MAV_AUTOPILOT_GENERIC = mavlink2.MAV_AUTOPILOT_GENERIC
MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA


class ControlsIn(NamedTuple):
    """HIL_ACTUATOR_CONTROLS: normalized surge and yaw commands in [-1, 1]."""

    time_usec: int
    surge: float
    yaw: float
    armed: bool
    lockstep: bool
    source_system: int
    source_component: int


class CommandIn(NamedTuple):
    """COMMAND_LONG or COMMAND_INT (x, y as params 5, 6: 1e-7 degrees) to this system; raw: the packet as it came,
    for a router to pass on."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    target_component: int = 0
    raw: bytes = b""


class HeartbeatIn(NamedTuple):
    source_system: int
    source_component: int
    mav_type: int
    raw: bytes = b""


class MissionIn(NamedTuple):
    """A mission-protocol message to this vehicle (mission/mavlink/protocol.py): kind "count", "item", "request_list",
    "request", "ack", "clear_all" or "set_current"; n the count, seq or result; item for "item"."""

    kind: str
    peer: tuple[int, int]
    n: int
    mission_type: int
    item: Item | None = None
    raw: bytes = b""  # "set_current": the packet, for a vehicle that passes it on


class RelayIn(NamedTuple):
    """A message for someone else that a router passes on: STATUSTEXT, COMMAND_ACK, MISSION_ITEM_REACHED,
    or a command to another component. target (sysid, compid) when it names one."""

    msg_type: str
    source: tuple[int, int]
    target: tuple[int, int] | None
    command: int | None  # COMMAND_ACK's command and result
    result: int | None
    raw: bytes
    text: tuple[int, bytes, int, int] | None = None  # STATUSTEXT's severity, text, id and chunk_seq


class RcOverrideIn(NamedTuple):
    """RC_CHANNELS_OVERRIDE: chan1..chan8 raw values (65535 = leave alone, 0 = release)."""

    channels: tuple[int, ...]
    source_system: int


class ManualControlIn(NamedTuple):
    """MANUAL_CONTROL: x, y, z, r in [-1000, 1000] (Rover: y steering, z throttle)."""

    x: int
    y: int
    z: int
    r: int
    source_system: int


class VelocityTargetIn(NamedTuple):
    """SET_POSITION_TARGET_LOCAL_NED as Rover reads it: type_mask, frame, velocity [m/s], yaw rate [rad/s]."""

    type_mask: int
    frame: int
    vx: float
    vy: float
    yaw_rate: float
    source_system: int


class SetModeIn(NamedTuple):
    """SET_MODE (#11): custom_mode."""

    custom_mode: int
    source_system: int


class NavReportIn(NamedTuple):
    """The autopilot's navigation report (NAV_CONTROLLER_OUTPUT, MISSION_CURRENT), relayed to ground stations."""

    nav_bearing_deg: int
    target_bearing_deg: int
    wp_dist_m: int
    xtrack_error_m: float
    aspd_error_mps: float
    seq: int
    total: int


class TimesyncIn(NamedTuple):
    """A TIMESYNC request (tc1 = 0) or answer: tc1, ts1 [ns]."""

    tc1: int
    ts1: int


class ParamRequestIn(NamedTuple):
    """PARAM_REQUEST_LIST (name None, index -1), PARAM_REQUEST_READ (a name or an index) or PARAM_SET (value)."""

    name: str | None
    index: int
    value: float | None
    source_system: int


Inbound = (ControlsIn | CommandIn | TimesyncIn | HeartbeatIn | RcOverrideIn | ManualControlIn | VelocityTargetIn
           | SetModeIn | NavReportIn | ParamRequestIn | MissionIn | RelayIn)
GLOBAL_FRAMES_FLOAT = (0, 3, 10)  # MISSION_ITEM (float x, y in degrees) in a global frame: made _INT here
NOT_A_POSITION = 2**31 - 1  # a non-finite MISSION_ITEM latitude or longitude, as an int no position has


def _item(msg: mavlink2.MAVLink_message, ints: bool) -> Item:
    """MISSION_ITEM_INT as it is, or MISSION_ITEM with its float latitude and longitude in 1e-7 degrees."""
    x, y = msg.x, msg.y
    if not ints and msg.frame in GLOBAL_FRAMES_FLOAT:
        x = round(x * 1e7) if math.isfinite(x) and abs(x) < 1e3 else NOT_A_POSITION
        y = round(y * 1e7) if math.isfinite(y) and abs(y) < 1e3 else NOT_A_POSITION
    elif not ints:
        x = round(x * 1e4) if math.isfinite(x) and abs(x) < 1e5 else NOT_A_POSITION
        y = round(y * 1e4) if math.isfinite(y) and abs(y) < 1e5 else NOT_A_POSITION
    return Item(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), int(x), int(y),
                float(msg.z), int(getattr(msg, "mission_type", 0)))


class VehicleLink(Endpoint):
    """One MAVLink connection of the vehicle (sysid 1, component 1 by default)."""

    def __init__(
        self, url: str, tlog: TlogWriter | None = None, sysid: int = VEHICLE_SYSID, compid: int = VEHICLE_COMPID
    ) -> None:
        super().__init__(url, sysid, compid, tlog)
        self.sysid = sysid
        self.compid = compid
        self.name = "autopilot link"  # in the vehicle's words; the Vehicle names its GCS link "gcs link"
        self._nav: tuple[int, int, int, float, float] | None = None  # the last NAV_CONTROLLER_OUTPUT heard

    def _translate(self, msg: mavlink2.MAVLink_message) -> Inbound | None:
        mtype = msg.get_type()
        if mtype == "HIL_ACTUATOR_CONTROLS":
            c = msg.controls
            surge, yaw = c[CONTROL_SURGE], c[CONTROL_YAW]
            if not (math.isfinite(surge) and math.isfinite(yaw)):
                self.rejected += 1
                return None
            return ControlsIn(
                int(msg.time_usec), surge, yaw,
                bool(msg.mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED), bool(msg.flags & FLAG_LOCKSTEP),
                msg.get_srcSystem(), msg.get_srcComponent(),
            )
        if mtype in ("COMMAND_LONG", "COMMAND_INT"):
            if msg.target_system not in (0, self.sysid):
                return None
            if mtype == "COMMAND_LONG":
                params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            else:
                params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
            return CommandIn(int(msg.command), params, msg.get_srcSystem(), msg.get_srcComponent(),
                             int(msg.target_component), bytes(msg.get_msgbuf()))
        if mtype == "TIMESYNC":
            return TimesyncIn(int(msg.tc1), int(msg.ts1))
        if mtype == "HEARTBEAT":
            return HeartbeatIn(msg.get_srcSystem(), msg.get_srcComponent(), int(msg.type), bytes(msg.get_msgbuf()))
        if mtype.startswith("MISSION_") and mtype != "MISSION_CURRENT":
            return self._mission(msg, mtype)
        if mtype in ("STATUSTEXT", "COMMAND_ACK"):
            target = ((int(msg.target_system), int(msg.target_component)) if mtype == "COMMAND_ACK" else None)
            ack = mtype == "COMMAND_ACK"
            text = None if ack else (int(msg.severity), msg.text.encode("ascii", "replace"),
                                     int(getattr(msg, "id", 0)), int(getattr(msg, "chunk_seq", 0)))
            return RelayIn(mtype, (msg.get_srcSystem(), msg.get_srcComponent()), target,
                           int(msg.command) if ack else None, int(msg.result) if ack else None,
                           bytes(msg.get_msgbuf()), text)
        if mtype == "RC_CHANNELS_OVERRIDE":
            if msg.target_system != self.sysid:
                return None
            chans = (msg.chan1_raw, msg.chan2_raw, msg.chan3_raw, msg.chan4_raw,
                     msg.chan5_raw, msg.chan6_raw, msg.chan7_raw, msg.chan8_raw)
            return RcOverrideIn(tuple(int(c) for c in chans), msg.get_srcSystem())
        if mtype == "MANUAL_CONTROL":
            if msg.target != self.sysid:
                return None
            return ManualControlIn(int(msg.x), int(msg.y), int(msg.z), int(msg.r), msg.get_srcSystem())
        if mtype == "SET_POSITION_TARGET_LOCAL_NED":
            if msg.target_system != self.sysid:
                return None
            if not all(math.isfinite(v) for v in (msg.vx, msg.vy, msg.yaw_rate)):
                self.rejected += 1
                return None
            return VelocityTargetIn(int(msg.type_mask), int(msg.coordinate_frame), msg.vx, msg.vy, msg.yaw_rate,
                                    msg.get_srcSystem())
        if mtype == "SET_MODE":
            if msg.target_system != self.sysid:
                return None
            return SetModeIn(int(msg.custom_mode), msg.get_srcSystem())
        if mtype == "NAV_CONTROLLER_OUTPUT":
            if not all(math.isfinite(v) for v in (msg.xtrack_error, msg.aspd_error)):
                self.rejected += 1
                return None
            self._nav = (int(msg.nav_bearing), int(msg.target_bearing), int(msg.wp_dist), msg.xtrack_error,
                         msg.aspd_error)
            return None
        if mtype == "MISSION_CURRENT":
            if self._nav is None:
                return None
            return NavReportIn(*self._nav, int(msg.seq), int(msg.total))
        if mtype in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            if msg.target_system not in (0, self.sysid):
                return None
            if mtype == "PARAM_REQUEST_LIST":
                return ParamRequestIn(None, -1, None, msg.get_srcSystem())
            name = msg.param_id.rstrip("\x00") if isinstance(msg.param_id, str) else None
            if mtype == "PARAM_SET":
                if not (name and math.isfinite(msg.param_value)):
                    self.rejected += 1
                    return None
                return ParamRequestIn(name, -1, float(msg.param_value), msg.get_srcSystem())
            return ParamRequestIn(name or None, int(msg.param_index), None, msg.get_srcSystem())
        return None

    def _mission(self, msg: mavlink2.MAVLink_message, mtype: str) -> MissionIn | RelayIn | None:
        """The mission protocol's messages to this vehicle (target_component 0 or ours); MISSION_ITEM_REACHED
        (which has no target) to pass on."""
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "MISSION_ITEM_REACHED":
            return RelayIn(mtype, peer, None, None, None, bytes(msg.get_msgbuf()))
        if getattr(msg, "target_system", None) not in (0, self.sysid) or msg.target_component not in (0, self.compid):
            return None
        mission_type = int(getattr(msg, "mission_type", 0))
        if mtype == "MISSION_COUNT":
            return MissionIn("count", peer, int(msg.count), mission_type)
        if mtype in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            item = _item(msg, mtype == "MISSION_ITEM_INT")
            return MissionIn("item", peer, item.seq, item.mission_type, item)
        if mtype == "MISSION_REQUEST_LIST":
            return MissionIn("request_list", peer, 0, mission_type)
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return MissionIn("request", peer, int(msg.seq), mission_type)
        if mtype == "MISSION_ACK":
            return MissionIn("ack", peer, int(msg.type), mission_type)
        if mtype == "MISSION_CLEAR_ALL":
            return MissionIn("clear_all", peer, 0, mission_type)
        if mtype == "MISSION_SET_CURRENT":
            return MissionIn("set_current", peer, int(msg.seq), 0, raw=bytes(msg.get_msgbuf()))
        return None

    # --------------------------------------------------------------- outbound

    def forward(self, raw: bytes) -> None:
        """A packet from another link, as it came (a router's forwarding: its sender and signature kept)."""
        self.send_raw(raw)

    def send_statustext_chunk(self, severity: int, text: bytes, text_id: int, chunk_seq: int) -> None:
        """One STATUSTEXT (or chunk of one) as it came from another component, as this vehicle's own."""
        self.send(self.mav.statustext_encode(severity, text, text_id, chunk_seq))

    def send_mission_current(self, seq: int, total: int, state: int) -> None:
        """MISSION_CURRENT: the current item, the number of items after home, MISSION_STATE."""
        self.send(self.mav.mission_current_encode(max(0, min(65535, seq)), max(0, min(65535, total)), state))

    def send_heartbeat(self, armed: bool, custom_mode: int = 0, autopilot: int = MAV_AUTOPILOT_GENERIC) -> None:
        base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink2.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
        state = mavlink2.MAV_STATE_ACTIVE if armed else mavlink2.MAV_STATE_STANDBY
        self.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_SURFACE_BOAT, autopilot, base, custom_mode, state))

    def send_origin(self, kind: str, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        """GPS_GLOBAL_ORIGIN (kind "ekf") or HOME_POSITION (kind "home"): degE7, mm."""
        lat, lon, alt = round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000)
        if kind == "ekf":
            self.send(self.mav.gps_global_origin_encode(lat, lon, alt, 0))
        else:
            self.send(self.mav.home_position_encode(lat, lon, alt, 0.0, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0],
                                                    0.0, 0.0, 0.0, 0))

    def send_odometry(self, time_usec: int, x: float, y: float, psi: float, u: float, v: float, r: float) -> None:
        """ODOMETRY: NED position [m], attitude from yaw, body velocities [m/s], yaw rate [rad/s]."""
        self.send(self.mav.odometry_encode(
            time_usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
            x, y, 0.0, yaw_to_quaternion(psi), u, v, 0.0, 0.0, 0.0, r,
            _UNKNOWN_COVARIANCE, _UNKNOWN_COVARIANCE, 0, mavlink2.MAV_ESTIMATOR_TYPE_NAIVE, 100,
        ))

    def send_attitude(self, time_boot_ms: int, psi: float, r: float) -> None:
        self.send(self.mav.attitude_encode(time_boot_ms, 0.0, 0.0, math.atan2(math.sin(psi), math.cos(psi)),
                                            0.0, 0.0, r))

    def send_global_position(
        self, time_boot_ms: int, lat_deg: float, lon_deg: float, alt_m: float, vn: float, ve: float, psi: float
    ) -> None:
        """GLOBAL_POSITION_INT: degE7, mm, cm/s, heading in cdeg [0, 36000)."""
        hdg = round(math.degrees(psi) * 100.0) % 36000
        self.send(self.mav.global_position_int_encode(
            time_boot_ms, round(lat_deg * 1e7), round(lon_deg * 1e7), round(alt_m * 1000), 0,
            _clamp16(vn * 100.0), _clamp16(ve * 100.0), 0, hdg,
        ))

    def send_local_position(self, time_boot_ms: int, x: float, y: float, vn: float, ve: float) -> None:
        self.send(self.mav.local_position_ned_encode(time_boot_ms, x, y, 0.0, vn, ve, 0.0))

    def send_sys_status(self, prearm: bool = False) -> None:
        """SYS_STATUS; prearm: report the pre-arm check as present and passing (ArduPilot reports it)."""
        bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK if prearm else 0
        self.send(self.mav.sys_status_encode(SENSORS_PRESENT | bit, SENSORS_PRESENT | bit, SENSORS_HEALTHY | bit,
                                             0, 12000, -1, -1, 0, 0, 0, 0, 0, 0))

    def send_ekf_status(self, flags: int) -> None:
        """EKF_STATUS_REPORT (ArduPilot's): the navigation filter's flags, variances 0 (healthy)."""
        self.send(self.mav.ekf_status_report_encode(flags, 0.0, 0.0, 0.0, 0.0, 0.0))

    def send_timesync(self, tc1_ns: int, ts1_ns: int) -> None:
        """TIMESYNC: the answer to a request (tc1 = our clock [ns], ts1 = the request's, echoed)."""
        self.send(self.mav.timesync_encode(tc1_ns, ts1_ns))

    def send_gps_raw(self, time_usec: int, lat_deg: float, lon_deg: float, alt_m: float, speed: float,
                     course: float) -> None:
        """GPS_RAW_INT: a 3-D fix of 12 satellites, HDOP 0.8; speed [m/s] and course over ground [rad]."""
        cog = round(math.degrees(course) * 100.0) % 36000
        self.send(self.mav.gps_raw_int_encode(time_usec, mavlink2.GPS_FIX_TYPE_3D_FIX, round(lat_deg * 1e7),
                                              round(lon_deg * 1e7), round(alt_m * 1000), 80, 120,
                                              min(65534, round(speed * 100.0)), cog, 12))

    def send_vfr_hud(self, speed: float, psi: float, throttle_pct: float) -> None:
        """VFR_HUD: speed over ground [m/s] as both speeds, heading [deg 0..359], throttle [%] (the field is
        unsigned, 0..100: reverse thrust shows as 0)."""
        self.send(self.mav.vfr_hud_encode(speed, speed, round(math.degrees(psi)) % 360,
                                          max(0, min(100, round(throttle_pct))), 0.0, 0.0))

    def send_nav_report(self, nav: NavReportIn) -> None:
        """The autopilot's NAV_CONTROLLER_OUTPUT and MISSION_CURRENT, as this vehicle's own."""
        self.send(self.mav.nav_controller_output_encode(0.0, 0.0, nav.nav_bearing_deg, nav.target_bearing_deg,
                                                        nav.wp_dist_m, 0.0, nav.aspd_error_mps, nav.xtrack_error_m))
        self.send(self.mav.mission_current_encode(nav.seq, nav.total, mavlink2.MISSION_STATE_ACTIVE))

    def send_param(self, name: str, value: float, count: int, index: int) -> None:
        self.send(self.mav.param_value_encode(name.encode("ascii")[:16], value, PARAM_TYPE_REAL32, count, index))

    def send_ack(self, command: int, result: int, target_system: int, target_component: int) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, target_system, target_component))


def _clamp16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
