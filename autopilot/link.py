"""The autopilot's MAVLink link: the only module on the steering side that imports pymavlink.

It turns the vehicle's messages into plain records (:class:`StateIn`,
:class:`HeartbeatIn`, :class:`AckIn`, :class:`TextIn`) and the
controller's commands into HIL_ACTUATOR_CONTROLS and COMMAND_LONG. Input
that is malformed, non-finite or from another system is counted and
dropped: a stray datagram cannot reach the controller.

The plumbing (MAVLink 2, per-datagram parsing, tlog) is
:class:`mission.link.Endpoint`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from pymavlink.dialects.v20 import common as mavlink2

from mission.link import Endpoint
from mission.wire import (
    AUTOPILOT_COMPID,
    AUTOPILOT_SYSID,
    CONTROL_SURGE,
    CONTROL_YAW,
    FLAG_LOCKSTEP,
    TlogWriter,
    quaternion_to_yaw,
)

MAV_CMD_COMPONENT_ARM_DISARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
MAV_RESULT_ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
MAV_MODE_FLAG_SAFETY_ARMED = mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
_ZEROS14 = [0.0] * 14


class StateIn(NamedTuple):
    """The vehicle's state from ODOMETRY: NED [m], heading [rad], body velocities [m/s], yaw rate [rad/s]."""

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


class AckIn(NamedTuple):
    command: int
    result: int


class TextIn(NamedTuple):
    severity: int
    text: str


Inbound = StateIn | HeartbeatIn | AckIn | TextIn


class AutopilotLink(Endpoint):
    """The autopilot's connection to one vehicle (sysid 255, component 191 by default)."""

    def __init__(
        self, url: str, tlog: TlogWriter | None = None, sysid: int = AUTOPILOT_SYSID, compid: int = AUTOPILOT_COMPID
    ) -> None:
        super().__init__(url, sysid, compid, tlog)
        self.vehicle: tuple[int, int] | None = None  # (sysid, compid) of the vehicle, from its heartbeat

    def _translate(self, msg: mavlink2.MAVLink_message) -> Inbound | None:
        mtype = msg.get_type()
        src = msg.get_srcSystem()
        if mtype == "HEARTBEAT":
            if msg.type in (mavlink2.MAV_TYPE_GCS, mavlink2.MAV_TYPE_ONBOARD_CONTROLLER):
                return None  # a ground station or another companion on the same link
            hb = HeartbeatIn(src, msg.get_srcComponent(), int(msg.type), int(msg.autopilot),
                             int(msg.base_mode), int(msg.custom_mode))
            if self.vehicle is None:
                self.vehicle = (hb.source_system, hb.source_component)
            return hb if src == self.vehicle[0] else None
        if self.vehicle is None or src != self.vehicle[0]:
            return None  # nothing counts before the vehicle is known, nor from anyone else
        if mtype == "ODOMETRY":
            return self._state(msg)
        if mtype == "COMMAND_ACK":
            return AckIn(int(msg.command), int(msg.result))
        if mtype == "STATUSTEXT":
            return TextIn(int(msg.severity), msg.text)
        return None

    def _state(self, msg: mavlink2.MAVLink_message) -> StateIn | None:
        q = msg.q
        values = (msg.x, msg.y, msg.vx, msg.vy, msg.yawspeed, *q)
        if not all(math.isfinite(v) for v in values):
            self.rejected += 1
            return None
        norm = math.sqrt(sum(c * c for c in q))
        if not 0.5 < norm < 1.5:
            self.rejected += 1
            return None
        psi = quaternion_to_yaw(q)
        if msg.child_frame_id == mavlink2.MAV_FRAME_BODY_FRD:
            u, v = msg.vx, msg.vy
        elif msg.child_frame_id == mavlink2.MAV_FRAME_LOCAL_NED:
            c, s = math.cos(psi), math.sin(psi)
            u, v = c * msg.vx + s * msg.vy, -s * msg.vx + c * msg.vy
        else:
            self.rejected += 1
            return None
        return StateIn(int(msg.time_usec), msg.x, msg.y, psi, u, v, msg.yawspeed)

    # --------------------------------------------------------------- outbound

    def send_heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(
            mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE,
        ))

    def send_controls(self, time_usec: int, surge: float, yaw: float, armed: bool, lockstep: bool) -> None:
        """HIL_ACTUATOR_CONTROLS answering the state stamped time_usec; surge, yaw in [-1, 1]."""
        controls = [0.0, 0.0, *_ZEROS14]
        controls[CONTROL_SURGE] = surge
        controls[CONTROL_YAW] = yaw
        self.send(self.mav.hil_actuator_controls_encode(
            time_usec, controls, MAV_MODE_FLAG_SAFETY_ARMED if armed else 0, FLAG_LOCKSTEP if lockstep else 0,
        ))

    def send_arm(self, arm: bool) -> None:
        sysid, compid = self.vehicle or (1, 1)
        self.send(self.mav.command_long_encode(
            sysid, compid, MAV_CMD_COMPONENT_ARM_DISARM, 0, 1.0 if arm else 0.0, 0, 0, 0, 0, 0, 0,
        ))
