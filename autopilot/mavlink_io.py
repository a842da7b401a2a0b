"""The autopilot's MAVLink link: the only module on the steering side that imports pymavlink.

It turns the vehicle's messages into plain records (:class:`StateIn` from
ODOMETRY; :class:`LocalPositionIn`, :class:`GlobalPositionIn`,
:class:`AttitudeIn`, :class:`OriginIn` from an ArduPilot boat;
:class:`HeartbeatIn`, :class:`AckIn`, :class:`TextIn`) and the autopilot's
outputs into MAVLink: HIL_ACTUATOR_CONTROLS (SITL), RC_CHANNELS_OVERRIDE or
MANUAL_CONTROL (ArduPilot MANUAL), SET_POSITION_TARGET_LOCAL_NED (GUIDED)
and COMMAND_LONG. Input that is malformed, non-finite or from another
system is counted and dropped: a stray datagram cannot reach the
controller.

The plumbing (MAVLink 2, per-datagram parsing, tlog) is
:class:`mission.mavlink.endpoint.Endpoint`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import ardupilotmega
from pymavlink.dialects.v20 import common as mavlink2

from mission.mavlink.ardupilot import RC_IGNORE, RC_RELEASE, TYPE_MASK_VELOCITY_YAW_RATE
from mission.mavlink.endpoint import Endpoint
from mission.mavlink.logs import TlogWriter
from mission.mavlink.protocol import Item
from mission.mavlink.wire import (
    AUTOPILOT_COMPID,
    CONTROL_SURGE,
    CONTROL_YAW,
    FLAG_LOCKSTEP,
    VEHICLE_COMPID,
    VEHICLE_SYSID,
    quaternion_to_yaw,
)

# pymavlink's numbers this side uses, named here so that nothing else of the side imports pymavlink (the
# other side names its own: the two share no code but mission/)
MAV_CMD_COMPONENT_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
MAV_CMD_DO_SET_MODE = mavlink2.MAV_CMD_DO_SET_MODE
MAV_CMD_SET_MESSAGE_INTERVAL = mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
MAV_CMD_REQUEST_MESSAGE = mavlink2.MAV_CMD_REQUEST_MESSAGE
MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
MAV_RESULT_TEMPORARILY_REJECTED = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
MAV_RESULT_FAILED = mavlink2.MAV_RESULT_FAILED
MAV_MODE_FLAG_SAFETY_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
MAV_AUTOPILOT_ARDUPILOTMEGA = mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA
MSG_ID = {
    "LOCAL_POSITION_NED": mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
    "ATTITUDE": mavlink2.MAVLINK_MSG_ID_ATTITUDE,
    "GLOBAL_POSITION_INT": mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    "GPS_GLOBAL_ORIGIN": mavlink2.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN,
    "HOME_POSITION": mavlink2.MAVLINK_MSG_ID_HOME_POSITION,
    "ODOMETRY": mavlink2.MAVLINK_MSG_ID_ODOMETRY,
    "SERVO_OUTPUT_RAW": mavlink2.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
}
_ZEROS14 = [0.0] * 14
BELIEVED = ("ODOMETRY", "LOCAL_POSITION_NED", "ATTITUDE", "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN",
            "HOME_POSITION", "COMMAND_ACK", "SYS_STATUS", "STATUSTEXT", "EKF_STATUS_REPORT")  # from the vehicle only
STATUSTEXT_CHUNK, MAX_CHUNKS = 50, 8  # STATUSTEXT.text holds 50 characters; a text of more comes in chunks


class StateIn(NamedTuple):
    """The vehicle's state from ODOMETRY: NED [m], heading [rad], body velocities [m/s], yaw rate [rad/s]. (The
    vessel side's VesselState and Measurement have the same fields: the two sides share no code but mission/,
    and the wire's contract, mission/mavlink/wire.py, is what keeps them in step.)"""

    time_usec: int
    x: float
    y: float
    psi: float
    u: float
    v: float
    r: float


class HeartbeatIn(NamedTuple):
    source_system: int
    source_component: int
    mav_type: int
    autopilot: int
    base_mode: int
    custom_mode: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)


class LocalPositionIn(NamedTuple):
    """LOCAL_POSITION_NED: position [m] and velocity [m/s] north-east, about the vehicle's EKF origin."""

    time_usec: int  # time_boot_ms * 1000
    x: float
    y: float
    vn: float
    ve: float


class GlobalPositionIn(NamedTuple):
    """GLOBAL_POSITION_INT: lat, lon [deg], velocity north, east [m/s]."""

    time_usec: int
    lat: float
    lon: float
    vn: float
    ve: float


class AttitudeIn(NamedTuple):
    """ATTITUDE: yaw [rad] and yaw rate [rad/s]."""

    time_usec: int
    yaw: float
    yawspeed: float


class OriginIn(NamedTuple):
    """GPS_GLOBAL_ORIGIN ("ekf") or HOME_POSITION ("home"): lat, lon [deg], alt [m]."""

    kind: str
    lat: float
    lon: float
    alt: float


class AckIn(NamedTuple):
    command: int
    result: int


class TextIn(NamedTuple):
    severity: int
    text: str


class TimesyncIn(NamedTuple):
    """A TIMESYNC answer from the vehicle: tc1 its clock [ns], ts1 our request's time echoed [ns]."""

    tc1: int
    ts1: int


class ReadyIn(NamedTuple):
    """SYS_STATUS as far as arming goes: does the vehicle report its pre-arm checks, and do they pass."""

    reports_prearm: bool
    prearm_ok: bool


class NavIn(NamedTuple):
    """EKF_STATUS_REPORT's flags (MAVLink EKF_STATUS_FLAGS): what the boat's navigation filter estimates."""

    flags: int

    # the state the laws need: attitude, horizontal velocity and an absolute horizontal position, and neither
    # ArduPilot's constant-position mode (no GPS yet: its EKF holds the position still) nor uninitialized
    NEED = (ardupilotmega.EKF_ATTITUDE | ardupilotmega.EKF_VELOCITY_HORIZ | ardupilotmega.EKF_POS_HORIZ_ABS)
    NOT = (ardupilotmega.EKF_CONST_POS_MODE | ardupilotmega.EKF_UNINITIALIZED)

    @property
    def ok(self) -> bool:
        return self.flags & self.NEED == self.NEED and not self.flags & self.NOT

    def missing(self) -> str:
        """What the flags lack, in words (for the wait's progress)."""
        words = [w for bit, w in ((ardupilotmega.EKF_ATTITUDE, "no attitude"), (ardupilotmega.EKF_VELOCITY_HORIZ,
                                  "no horizontal velocity"), (ardupilotmega.EKF_POS_HORIZ_ABS,
                                  "no absolute horizontal position")) if not self.flags & bit]
        words += [w for bit, w in ((ardupilotmega.EKF_CONST_POS_MODE, "constant-position mode"),
                                   (ardupilotmega.EKF_UNINITIALIZED, "uninitialized")) if self.flags & bit]
        return ", ".join(words) or "nothing"


class GcsHeartbeatIn(NamedTuple):
    """A ground station's HEARTBEAT (MAV_TYPE_GCS), passed on by the vehicle's router: the operator is there."""

    source_system: int
    source_component: int


class CommandIn(NamedTuple):
    """COMMAND_LONG or COMMAND_INT to this autopilot (component 0 or ours; with a vehicle that passes on the
    operator's mission commands, also the vehicle's), from anyone: who may command is the caller's decision.
    to_us: addressed to our component itself (an unknown one is then answered MAV_RESULT_UNSUPPORTED)."""

    command: int
    params: tuple[float, float, float, float, float, float, float]
    source_system: int
    source_component: int
    to_us: bool
    degE7: bool = False  # COMMAND_INT: params 5 and 6 are x, y as integers (lat, lon in 1e-7 deg)

    def lat_lon(self) -> tuple[float, float]:
        """Params 5 and 6 as latitude and longitude [deg], as the message carries them."""
        lat, lon = self.params[4], self.params[5]
        return (lat * 1e-7, lon * 1e-7) if self.degE7 else (lat, lon)


class MissionIn(NamedTuple):
    """A mission-protocol message from the vehicle to us (mission/mavlink/protocol.py's client side): kind "count",
    "item", "request" or "ack"; n the count, seq or result."""

    kind: str
    n: int
    mission_type: int
    item: Item | None = None


class MissionCurrentIn(NamedTuple):
    """The vehicle's MISSION_CURRENT: its current item and the number of items after home."""

    seq: int
    total: int


class SetCurrentIn(NamedTuple):
    """MISSION_SET_CURRENT to us (or passed on by the vehicle): jump to item seq."""

    seq: int
    source_system: int
    source_component: int


Inbound = (StateIn | LocalPositionIn | GlobalPositionIn | AttitudeIn | OriginIn | HeartbeatIn | AckIn | TextIn
           | ReadyIn | TimesyncIn | NavIn | GcsHeartbeatIn | CommandIn | MissionIn | MissionCurrentIn | SetCurrentIn)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def odometry_state(msg: mavlink2.MAVLink_message) -> StateIn | None:
    """ODOMETRY as a state: the heading from its quaternion, the velocity in the body frame (FRD as sent, or
    turned from LOCAL_NED); None where a value is not finite, the quaternion is not one, or the frame is
    neither."""
    q = msg.q
    values = (msg.x, msg.y, msg.vx, msg.vy, msg.yawspeed, *q)
    if not all(math.isfinite(v) for v in values):
        return None
    norm = math.sqrt(sum(c * c for c in q))
    if not 0.5 < norm < 1.5:
        return None
    psi = quaternion_to_yaw(q)
    if msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
        u, v = msg.vx, msg.vy
    elif msg.child_frame_id == mavlink2.MAV_FRAME_LOCAL_NED:
        c, s = math.cos(psi), math.sin(psi)
        u, v = c * msg.vx + s * msg.vy, -s * msg.vx + c * msg.vy
    else:
        return None
    return StateIn(int(msg.time_usec), msg.x, msg.y, psi, u, v, msg.yawspeed)


class AutopilotLink(Endpoint):
    """The autopilot's connection to one vehicle.

    Its ids follow MAVLink's convention for a companion computer: the vehicle's system id (``sysid`` None: the
    vehicle's, learnt from its heartbeat; 1 before that) and component 191 (MAV_COMP_ID_ONBOARD_COMPUTER).
    ArduPilot takes RC_CHANNELS_OVERRIDE and MANUAL_CONTROL only from its SYSID_MYGCS, so those go out under
    ``rc_sysid`` (default 255, ArduPilot's default SYSID_MYGCS) and nothing else does: this autopilot never
    heartbeats as a ground station (docs/operator.md, "Whose ids").
    """

    def __init__(
        self, url: str, tlog: TlogWriter | None = None, sysid: int | None = None, compid: int = AUTOPILOT_COMPID,
        rc_sysid: int = 255, vehicle_commands: bool = False,
    ) -> None:
        super().__init__(url, sysid or VEHICLE_SYSID, compid, tlog)
        self.learn_sysid = sysid is None
        self.compid = compid
        self.rc_sysid = rc_sysid
        self.vehicle_commands = vehicle_commands  # the vehicle passes on commands its operator sent it (SITL)
        self.vehicle: tuple[int, int] | None = None  # (sysid, compid) of the vehicle, from its heartbeat
        self.foreign: dict[tuple[int, int], int] = {}  # state, acks and texts dropped, by (sysid, compid)
        self._chunks: dict[int, list[str]] = {}  # STATUSTEXT chunks by id, until the text is whole
        self.exclusive = True  # udpin: the vehicle's address only, while it is heard (Endpoint)

    @property
    def sysid(self) -> int:
        return int(self.mav.srcSystem)

    @staticmethod
    def _vehicle_heartbeat(msg: mavlink2.MAVLink_message) -> bool:
        """A flight controller's heartbeat: not a ground station's, another companion's, a camera's or a
        router's."""
        return (msg.get_type() == "HEARTBEAT"
                and msg.type not in (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER)
                and msg.autopilot != mavlink2.MAV_AUTOPILOT_INVALID)

    def _is_peer(self, msg: mavlink2.MAVLink_message) -> bool:
        """udpin: replies go to the vehicle only (before it is known, to the first vehicle heartbeat's sender)."""
        if self.vehicle is None:
            return self._vehicle_heartbeat(msg)
        return (msg.get_srcSystem(), msg.get_srcComponent()) == self.vehicle

    def _translate(self, msg: mavlink2.MAVLink_message) -> Inbound | None:
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS:
                return GcsHeartbeatIn(src, msg.get_srcComponent())
            if not self._vehicle_heartbeat(msg):
                return None
            hb = HeartbeatIn(src, msg.get_srcComponent(), int(msg.type), int(msg.autopilot),
                             int(msg.base_mode), int(msg.custom_mode))
            if self.vehicle is None:
                self.vehicle = (hb.source_system, hb.source_component)
                if self.learn_sysid:
                    self.mav.srcSystem = hb.source_system  # a companion shares its vehicle's system id
            return hb if (src, hb.source_component) == self.vehicle else None  # not a camera's, not a gimbal's
        if mtype in ("COMMAND_LONG", "COMMAND_INT", "MISSION_SET_CURRENT"):
            return self._command(msg, mtype)
        if self.vehicle is None or (src, msg.get_srcComponent()) != self.vehicle:
            # nothing counts before the vehicle is known, nor from anyone else: not another component of its
            # system (a companion, a camera, a spoofer), whose timestamps and positions are not the vehicle's
            if self.vehicle is not None and mtype in BELIEVED:
                who = (src, msg.get_srcComponent())
                self.foreign[who] = self.foreign.get(who, 0) + 1
            return None
        if mtype == "ODOMETRY":
            state = odometry_state(msg)
            if state is None:
                self.rejected += 1
            return state
        if mtype == "LOCAL_POSITION_NED":
            if not _finite(msg.x, msg.y, msg.vx, msg.vy):
                self.rejected += 1
                return None
            return LocalPositionIn(int(msg.time_boot_ms) * 1000, msg.x, msg.y, msg.vx, msg.vy)
        if mtype == "ATTITUDE":
            if not (_finite(msg.yaw, msg.yawspeed) and abs(msg.yaw) <= 7.0):
                self.rejected += 1
                return None
            return AttitudeIn(int(msg.time_boot_ms) * 1000, msg.yaw, msg.yawspeed)
        if mtype == "GLOBAL_POSITION_INT":
            lat, lon = msg.lat * 1e-7, msg.lon * 1e-7
            if msg.lat == 0 and msg.lon == 0:
                return None  # what a boat without a fix yet sends: well formed, nothing to use
            if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
                self.rejected += 1
                return None
            return GlobalPositionIn(int(msg.time_boot_ms) * 1000, lat, lon, msg.vx * 0.01, msg.vy * 0.01)
        if mtype in ("GPS_GLOBAL_ORIGIN", "HOME_POSITION"):
            lat, lon = msg.latitude * 1e-7, msg.longitude * 1e-7
            if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
                self.rejected += 1
                return None
            return OriginIn("ekf" if mtype == "GPS_GLOBAL_ORIGIN" else "home", lat, lon, msg.altitude * 1e-3)
        if mtype == "COMMAND_ACK":
            return AckIn(int(msg.command), int(msg.result))
        if mtype == "SYS_STATUS":
            bit = mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            return ReadyIn(bool(msg.onboard_control_sensors_present & bit),
                           bool(msg.onboard_control_sensors_health & bit))
        if mtype == "EKF_STATUS_REPORT":
            return NavIn(int(msg.flags))
        if mtype == "STATUSTEXT":
            return self._text(msg)
        if mtype == "TIMESYNC":
            return TimesyncIn(int(msg.tc1), int(msg.ts1)) if msg.tc1 != 0 else None  # an answer, not a request
        if mtype == "MISSION_CURRENT":
            return MissionCurrentIn(int(msg.seq), int(msg.total))
        if mtype in ("MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"):
            return self._mission(msg, mtype)
        return None

    def _addressed(self, msg: mavlink2.MAVLink_message) -> tuple[bool, bool]:
        """(for us, to our component itself): a target of our system (or 0) and component 0 or ours, or the
        vehicle's where the vehicle passes its operator's commands on."""
        if int(msg.target_system) not in (0, self.sysid):
            return False, False
        comp = int(msg.target_component)
        vehicle_comp = self.vehicle[1] if self.vehicle is not None else VEHICLE_COMPID
        return comp in (0, self.compid) or (self.vehicle_commands and comp == vehicle_comp), comp == self.compid

    def _command(self, msg: mavlink2.MAVLink_message, mtype: str) -> CommandIn | SetCurrentIn | None:
        """An operator's command, from anyone (the caller applies the trust model), if it is addressed to us."""
        ours, to_us = self._addressed(msg)
        if not ours:
            return None
        src, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if mtype == "MISSION_SET_CURRENT":
            return SetCurrentIn(int(msg.seq), src, comp)
        if mtype == "COMMAND_LONG":
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y), msg.z)
        return CommandIn(int(msg.command), tuple(float(v) for v in p), src, comp, to_us,  # type: ignore[arg-type]
                         mtype == "COMMAND_INT")

    def _mission(self, msg: mavlink2.MAVLink_message, mtype: str) -> MissionIn | None:
        """The vehicle's side of a transfer we started (download or upload), addressed to us."""
        if (int(msg.target_system), int(msg.target_component)) != (self.sysid, self.compid):
            return None
        mission_type = int(getattr(msg, "mission_type", 0))
        if mtype == "MISSION_COUNT":
            return MissionIn("count", int(msg.count), mission_type)
        if mtype == "MISSION_ITEM_INT":
            item = Item(int(msg.seq), int(msg.frame), int(msg.command), int(msg.current), int(msg.autocontinue),
                        float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4), int(msg.x),
                        int(msg.y), float(msg.z), mission_type)
            return MissionIn("item", item.seq, mission_type, item)
        if mtype in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return MissionIn("request", int(msg.seq), mission_type)
        return MissionIn("ack", int(msg.type), mission_type)

    def dropped_text(self) -> str:
        text = super().dropped_text()
        if self.foreign:
            text += ", " + ", ".join(f"{n} from {s}:{c} (not the vehicle) ignored"
                                     for (s, c), n in self.foreign.items())
        return text

    def _text(self, msg: mavlink2.MAVLink_message) -> TextIn | None:
        """STATUSTEXT, with a long text's chunks (MAVLink 2: the same id, chunk_seq 0, 1, ...; ArduPilot splits
        at 50 characters) joined again; a chunk of under 50 characters ends the text."""
        text, text_id = msg.text, int(getattr(msg, "id", 0))
        if text_id == 0:
            return TextIn(int(msg.severity), text)
        parts = self._chunks.setdefault(text_id, [])
        parts.append(text)
        if len(text) >= STATUSTEXT_CHUNK and len(parts) < MAX_CHUNKS:
            return None
        del self._chunks[text_id]
        return TextIn(int(msg.severity), "".join(parts))

    # --------------------------------------------------------------- outbound

    def send_timesync(self, ts1_ns: int) -> None:
        """A TIMESYNC request (tc1 = 0): the vehicle answers with its clock (autopilot/clock.py)."""
        self.send(self.mav.timesync_encode(0, ts1_ns))

    def send_heartbeat(self, active: bool = True) -> None:
        """What this is: an onboard controller, no autopilot of its own; MAV_STATE_ACTIVE while it runs a mission,
        MAV_STATE_STANDBY while it waits."""
        self.send(self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0,
            mavlink2.MAV_STATE_ACTIVE if active else mavlink2.MAV_STATE_STANDBY,
        ))

    def send_command_ack(self, command: int, result: int, target: tuple[int, int]) -> None:
        self.send(self.mav.command_ack_encode(command, result, 0, 0, *target))

    def send_mission_current(self, seq: int, total: int, state: int) -> None:
        """MISSION_CURRENT: the item the boat is heading for, the number after home, MISSION_STATE."""
        self.send(self.mav.mission_current_encode(max(0, min(65535, seq)), max(0, min(65535, total)), state))

    def send_home_position(self, lat: float, lon: float, alt: float, x: float, y: float) -> None:
        """HOME_POSITION: home at lat, lon [deg], alt [m], and x, y [m] in the path frame (NED, z 0)."""
        self.send(self.mav.home_position_encode(round(lat * 1e7), round(lon * 1e7), round(alt * 1000), x, y, 0.0,
                                                [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0))

    def send_mission_item_reached(self, seq: int) -> None:
        self.send(self.mav.mission_item_reached_encode(max(0, min(65535, seq))))

    # the mission protocol's client (mission.mavlink.protocol.Outbox): Endpoint's mission_* methods

    def send_nav_report(self, psi_d: float, psi_F: float, dist_m: float, y_e: float, speed_error: float,
                        seq: int, total: int) -> None:
        """NAV_CONTROLLER_OUTPUT (desired heading psi_d and path direction psi_F [rad] as bearings [deg],
        distance to the path's end [m], cross-track error y_e [m], u_d - u [m/s]) and MISSION_CURRENT (the next
        waypoint of a waypoint path, of total), for the vehicle to show ground stations."""
        def bearing(a: float) -> int:
            return round(math.degrees(a)) % 360

        self.send(self.mav.nav_controller_output_encode(0.0, 0.0, bearing(psi_d), bearing(psi_F),
                                                        max(0, min(65535, round(dist_m))), 0.0, speed_error, y_e))
        self.send(self.mav.mission_current_encode(max(0, min(65535, seq)), max(0, min(65535, total)),
                                                  mavlink2.MISSION_STATE_ACTIVE))

    def send_controls(self, time_usec: int, surge: float, yaw: float, armed: bool, lockstep: bool) -> None:
        """HIL_ACTUATOR_CONTROLS answering the state stamped time_usec; surge, yaw in [-1, 1]."""
        controls = [0.0, 0.0, *_ZEROS14]
        controls[CONTROL_SURGE] = surge
        controls[CONTROL_YAW] = yaw
        self.send(self.mav.hil_actuator_controls_encode(
            time_usec, controls, MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, FLAG_LOCKSTEP if lockstep else 0,
        ))

    def _target(self) -> tuple[int, int]:
        return self.vehicle or (1, 1)

    def send_command(self, command: int, *params: float) -> None:
        """COMMAND_LONG to the vehicle with up to seven parameters (the rest 0)."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self.send(self.mav.command_long_encode(*self._target(), command, 0, *p))

    def send_arm(self, arm: bool) -> None:
        self.send_command(MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0)

    def send_set_mode(self, custom_mode: int) -> None:
        """MAV_CMD_DO_SET_MODE with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: ArduPilot's mode numbers."""
        self.send_command(MAV_CMD_DO_SET_MODE, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom_mode)

    def send_message_interval(self, name: str, interval_us: float) -> None:
        self.send_command(MAV_CMD_SET_MESSAGE_INTERVAL, MSG_ID[name], interval_us)

    def send_request_message(self, name: str) -> None:
        self.send_command(MAV_CMD_REQUEST_MESSAGE, MSG_ID[name])

    def _send_as_rc(self, msg: mavlink2.MAVLink_message) -> None:
        """Under rc_sysid, the one system ArduPilot takes overrides from (SYSID_MYGCS)."""
        own = self.mav.srcSystem
        self.mav.srcSystem = self.rc_sysid
        try:
            self.send(msg)
        finally:
            self.mav.srcSystem = own

    def send_rc_override(self, steering_pwm: int, throttle_pwm: int) -> None:
        """RC_CHANNELS_OVERRIDE: ch1 steering, ch3 throttle [us]; every other channel left alone."""
        i = RC_IGNORE
        self._send_as_rc(self.mav.rc_channels_override_encode(
            *self._target(), steering_pwm, i, throttle_pwm, i, i, i, i, i, *([0] * 10),
        ))

    def send_rc_release(self) -> None:
        """Hand ch1 and ch3 back to the boat's RC receiver."""
        i, r = RC_IGNORE, RC_RELEASE
        self._send_as_rc(self.mav.rc_channels_override_encode(*self._target(), r, i, r, i, i, i, i, i, *([0] * 10)))

    def send_manual_control(self, steering: float, throttle: float) -> None:
        """MANUAL_CONTROL as Rover reads it: y steering, z throttle, both in [-1000, 1000]."""
        y = round(max(-1.0, min(1.0, steering)) * 1000)
        z = round(max(-1.0, min(1.0, throttle)) * 1000)
        self._send_as_rc(self.mav.manual_control_encode(self._target()[0], 0, y, z, 0, 0))

    def send_velocity_yaw_rate(self, time_usec: int, speed: float, yaw_rate: float) -> None:
        """SET_POSITION_TARGET_LOCAL_NED, type_mask 1511, MAV_FRAME_BODY_NED: the forward speed [m/s] as the body
        frame's vx, and the yaw rate [rad/s]. Not MAV_FRAME_LOCAL_NED's (north, east) velocity: with a yaw rate,
        Rover takes the sign of vx as the direction in every frame (GCS_MAVLINK_Rover::
        handle_set_position_target_local_ned, speed_dir), so a boat heading south of west or east was sent
        astern at full speed (measured: the blueboat diverged at 250 s, u <= 0)."""
        self.send(self.mav.set_position_target_local_ned_encode(
            (time_usec // 1000) & 0xFFFFFFFF, *self._target(), mavlink2.MAV_FRAME_BODY_NED,
            TYPE_MASK_VELOCITY_YAW_RATE, 0.0, 0.0, 0.0, speed, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, yaw_rate,
        ))
