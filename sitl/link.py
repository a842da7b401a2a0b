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
:class:`mission.link.Endpoint`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

from mission.link import Endpoint
from mission.wire import (
    CONTROL_SURGE,
    CONTROL_YAW,
    FLAG_LOCKSTEP,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
    TlogWriter,
    yaw_to_quaternion,
)

NAN = float("nan")
_UNKNOWN_COVARIANCE = [NAN] + [0.0] * 20  # ODOMETRY: NaN first element = unknown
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
}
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


class CommandIn(NamedTuple):
    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int


class HeartbeatIn(NamedTuple):
    source_system: int
    source_component: int
    mav_type: int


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


Inbound = ControlsIn | CommandIn | HeartbeatIn | RcOverrideIn | ManualControlIn | VelocityTargetIn | SetModeIn


class VehicleLink(Endpoint):
    """One MAVLink connection of the vehicle (sysid 1, component 1 by default)."""

    def __init__(
        self, url: str, tlog: TlogWriter | None = None, sysid: int = VEHICLE_SYSID, compid: int = VEHICLE_COMPID
    ) -> None:
        super().__init__(url, sysid, compid, tlog)
        self.sysid = sysid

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
            )
        if mtype == "COMMAND_LONG":
            if msg.target_system not in (0, self.sysid):
                return None
            params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
            return CommandIn(int(msg.command), params, msg.get_srcSystem(), msg.get_srcComponent())
        if mtype == "HEARTBEAT":
            return HeartbeatIn(msg.get_srcSystem(), msg.get_srcComponent(), int(msg.type))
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
        return None

    # --------------------------------------------------------------- outbound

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

    def send_sys_status(self) -> None:
        sensors = 0
        self.send(self.mav.sys_status_encode(sensors, sensors, sensors, 0, 12000, -1, -1, 0, 0, 0, 0, 0, 0))

    def send_statustext(self, text: str, severity: int = mavlink2.MAV_SEVERITY_WARNING) -> None:
        self.send(self.mav.statustext_encode(severity, text[:50].encode("ascii", "replace")))

    def send_ack(self, command: int, result: int, target_system: int, target_component: int) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, target_system, target_component))


def _clamp16(x: float) -> int:
    return max(-32768, min(32767, round(x)))
